"""The training step: random rays across all training views, rendered through the field,
an Adam step on the mean squared error.

Each step draws pixels over every pixel of every training image (``batches.RayBatches``:
uniformly, or by their error, ``errormap``),
jitters the ray inside its pixel (the ground truth integrates the pixel's area), renders the
rays through ``render.volume`` with jittered stratified samples, and takes an Adam step on
the mean squared error (the report's SSD divided by 3 * rays, which only rescales the
gradient Adam normalises anyway). With the occupancy grid the loss and its backward pass
are a frozen function (``fields.frozen``): replayed, not traced again. How many rays, and
at which learning rate, is ``schedule``'s; ``loop.train`` runs the steps in a run folder.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from . import checkpoint, exposure, poses, smoothness
from .batches import RayBatches
from .config import TrainConfig
from .schedule import distortion_weight, learning_rate, pose_learning_rate, pose_penalty_share, rays_for
from ..data import Split
from ..data.frame import Frame
from ..fields.frozen import FrozenFunction
from ..progress import bar as progress_bar
from ..render import march, spacing, volume


class TrainingDiverged(RuntimeError):
    pass


# Instant-NGP's Adam constants, the hash field's (``new_optimizer``; the races' variants).
HASH_ADAM = dict(beta_1=0.9, beta_2=0.99, epsilon=1e-15)


def new_optimizer(config: TrainConfig):
    """Adam; for the hash field with Instant-NGP's settings (``HASH_ADAM``)."""
    if config.field == "hash":
        return mi.ad.Adam(lr=config.lr, **HASH_ADAM)
    return mi.ad.Adam(lr=config.lr)


@dataclass
class StepResult:
    loss: float
    rays: int
    evaluated: int      # field evaluations with gradients
    generated: int      # samples placed (with a grid: in occupied cells)
    lr: float


class Trainer:
    """The training step: a field, its optimiser and occupancy grid, and the rays to draw.

    With ``learn_field`` false the field and grid stay as they are and only the views' pose
    corrections learn (``config.refine_poses``): held-out views' poses found against a
    trained field (``refine_views``)."""

    def __init__(self, config: TrainConfig, split: Split, field=None, optimizer=None, grid=None,
                 samples_per_ray: float = math.nan, learn_field: bool = True):
        self.config = config
        config.take_range(split)
        self.frame = split.frame
        self.object_box = split.object_box
        self.given_poses = split.field_poses    # (N, 4, 4) float64, in the field's frame
        # Pixels drawn by their error (``errormap``) where the field learns and it is asked for.
        self.batches = RayBatches(split, config.seed, config.random_background,
                                  config.error_map if learn_field else 0.0)
        self.field = field if field is not None else config.new_field(split)
        self.learn_field = learn_field
        if optimizer is None:
            optimizer = new_optimizer(config)
            if learn_field:
                checkpoint.attach(optimizer, self.field)
        self.opt = optimizer
        # A learned gain per training image (``exposure``): for photos, whose exposure varies.
        self.exposure = learn_field and (config.exposure if config.exposure is not None else split.capture)
        if self.exposure and exposure.NAME not in optimizer:
            optimizer[exposure.NAME] = exposure.initial(len(split))
        # A learned pose correction per training image (``poses``).
        self.refine = bool(config.refine_poses)
        if self.refine and poses.NAME not in optimizer:
            optimizer[poses.NAME] = poses.initial(len(split))
        self.pivots = mi.Float(poses.pivots(self.given_poses).astype(np.float32).reshape(-1)) if self.refine else None
        if grid is None:
            grid = config.new_grid()
            if grid is not None:
                # (Silhouettes carve only where the poses are trusted: where they disagree,
                # they carve the object away, and grown to cover the error they still cut in.)
                grid.carve(split.field_poses, split.intrinsics, split.width, split.height,
                           split.alpha if config.grid_carve and not self.refine else None)
        self.grid = grid
        self.samples_per_ray = samples_per_ray  # of the last step: sizes the next one
        self.last_result = None                 # the last step's StepResult
        # One frozen loss per distortion weight (a recording holds its weight as a constant).
        self._packed_loss = {0.0: FrozenFunction(self._plain_loss_fn),
                             config.distortion: FrozenFunction(self._distorted_loss_fn)}

    @classmethod
    def resume(cls, config: TrainConfig, split: Split, checkpoint_file, samples_per_ray: float = math.nan):
        """(the ``Trainer`` of a saved run, its step count): field, Adam's moments and grid
        from ``checkpoint_file`` (a run saved without a grid gets a new one)."""
        opt = new_optimizer(config)
        field, meta, grid = checkpoint.load(checkpoint_file, kind=config.field, optimizer=opt)
        return cls(config, split, field, opt, grid, samples_per_ray), meta["step"]

    def step(self, step: int, progress: float, rays: int | None = None, phase=None) -> StepResult:
        """Step number ``step`` at ``progress`` (in [0, 1]) of the budget; ``rays``: that many
        rays instead of ``rays_for``'s. ``phase(name)``, where given, returns a context
        manager that each phase of the step runs in (``scripts/bench_phases.py`` times them)."""
        phase = phase or volume.no_phase
        config, field, opt, grid = self.config, self.field, self.opt, self.grid
        lr = self._prepare(step, progress, phase)
        rays = rays or rays_for(config, self.samples_per_ray, progress)
        stencils = smoothness.stencils_for(rays) if config.depth_smoothness and self.learn_field else 0
        with phase("drawing rays"):
            batch = self.batches.draw(step, rays, stencils)
        o, d, target, seed, background, image = (batch.o, batch.d, batch.target, batch.seed, batch.background,
                                                 batch.image)
        params, fixed = self._inputs(batch, progress)
        if grid is None:
            with phase("rendering, loss and backward pass"):
                if self.refine:
                    o, d = poses.correct(params[poses.NAME], self.pivots, o, d, image)
                out = volume.render_rays(field, o, d, config.near, config.far, config.samples, background,
                                         jitter_seed=seed)
                rgb = out.rgb * exposure.gains(params[exposure.NAME], image) if self.exposure else out.rgb
                loss, errors = _loss_backward(rgb, target, regulariser=self._pose_penalty(params, fixed),
                                              ray_weight=batch.weight)
            evaluated = generated = out.generated
        else:
            # The march places samples along the corrected rays (no gradient in the cells'
            # choice); the frozen loss corrects them again, differentiably, to place them.
            o_march, d_march = (poses.correct(dr.detach(params[poses.NAME]), self.pivots, o, d, image)
                                if self.refine else (o, d))
            s, generated = volume.marched_to_stop(field, grid, o_march, d_march, config.near, config.far,
                                                  config.samples, jitter_seed=seed,
                                                  stop_transmittance=config.stop_transmittance, phase=phase)
            dr.eval(o, d)
            with phase("loss and backward pass (frozen)"):
                loss, errors = self._packed_loss[distortion_weight(config, progress)](
                    params, fixed, o, d, s.t, s.delta, s.ray, s.valid, s.offset, s.count, target, background,
                    image)
            evaluated = s.total
        if batch.tile is not None:
            with phase("error map"):
                self.batches.error_map.record(step, batch.tile, errors)
        loss_value = float(loss.numpy().reshape(-1)[0])
        if not math.isfinite(loss_value):
            raise TrainingDiverged(f"loss became {loss_value} at step {step}")
        with phase("Adam"):
            opt.step()
            dr.eval(*[opt[k] for k in params if k in opt])
        self.samples_per_ray = generated / rays
        self.last_result = StepResult(loss_value, rays, evaluated, generated, lr)
        return self.last_result

    def _prepare(self, step: int, progress: float, phase) -> float:
        """Set this step's learning rates and the field's parameters, update the occupancy grid
        where it is due; returns the field's learning rate."""
        config, field, opt, grid = self.config, self.field, self.opt, self.grid
        lr = learning_rate(config, progress)
        with phase("learning rate, parameters"):
            opt.set_learning_rate(lr)
            if self.refine:
                opt.set_learning_rate({poses.NAME: pose_learning_rate(config, progress)})
            if self.learn_field:
                field.set_params({k: opt[k] for k in field.params})
        with phase("occupancy update"):
            if grid is not None and self.learn_field:
                grid.update_every_n_steps(step, field.density, config.grid_every, config.grid_warmup)
        return lr

    def _inputs(self, batch, progress: float):
        """(the learned parameters of the loss: the field's, the exposures' and the poses' where
        learned; its fixed inputs: the views' pivots and the pose penalty's share where poses are
        refined, the rays' loss weights where drawn by the error map)."""
        params = dict(self.field.params)
        for name, learned in ((exposure.NAME, self.exposure), (poses.NAME, self.refine)):
            if learned:
                params[name] = self.opt[name]
        fixed = dict(pivots=self.pivots, penalty_share=dr.opaque(mi.Float, pose_penalty_share(self.config, progress))
                     ) if self.refine else {}
        if batch.weight is not None:
            fixed["ray_weight"] = batch.weight
        if batch.stencil_weight is not None:
            fixed.update(stencil_weight=batch.stencil_weight, depth_scale=batch.depth_scale)
        return params, fixed

    def _plain_loss_fn(self, params, *arrays):
        return self._packed_loss_fn(0.0, params, *arrays)

    def _distorted_loss_fn(self, params, *arrays):
        return self._packed_loss_fn(self.config.distortion, params, *arrays)

    def _packed_loss_fn(self, weight, params, fixed, o, d, t, delta, ray, valid, offset, count, target,
                        background, image):
        """The loss of the rays (origins o, unit directions d, of training images ``image``)
        of packed samples (distances t), with the distortion loss at ``weight``, and its
        gradient accumulated into ``params`` (the field's, and the exposure's and the pose
        corrections' where learned; ``fixed``: the corrections' pivots and penalty share, or
        empty); frozen (``frozen.FrozenFunction``, one per weight) in
        ``__init__``: replayed, it launches the recorded kernels of the field, compositing
        and the backward pass without tracing them again."""
        s = march.PackedSamples(t=t, delta=delta, ray=ray, valid=valid, offset=offset, count=count, total=0)
        c = self.config
        distortion = weight > 0 and spacing.coordinates(self.grid, o, d, s, c.near, c.far, c.samples)
        if poses.NAME in params:
            o, d = poses.correct(params[poses.NAME], fixed["pivots"], o, d, image)
        x, _ = volume.sample_points(o, d, s)
        with self.field.using({k: v for k, v in params.items() if k in self.field.params}):
            out = volume.shade_packed(self.field, x, d, s, background, c.stop_transmittance, distortion=distortion)
        rgb = out.rgb * exposure.gains(params[exposure.NAME], image) if exposure.NAME in params else out.rgb
        regulariser = self._pose_penalty(params, fixed)
        if "stencil_weight" in fixed:
            prior = c.depth_smoothness * smoothness.penalty(out.depth, out.opacity, fixed["depth_scale"],
                                                            fixed["stencil_weight"])
            regulariser = prior if regulariser is None else regulariser + prior
        return _loss_backward(rgb, target, out.distortion, weight, regulariser, ray_weight=fixed.get("ray_weight"))

    def _pose_penalty(self, params, fixed):
        if poses.NAME not in params:
            return None
        return fixed["penalty_share"] * poses.penalty(params[poses.NAME], self.config.pose_rotation_penalty,
                                               self.config.pose_translation_penalty)

    def refined_poses(self) -> np.ndarray:
        """(N, 4, 4) the views' poses in the field's frame with their corrections (float64)."""
        if not self.refine:
            return self.given_poses
        return poses.apply(self.given_poses, np.asarray(self.opt[poses.NAME].numpy(), np.float64))

    def aligned_frame(self) -> Frame:
        """The frame (world -> field) the field lies in: the data's, followed by the similarity
        that takes the given poses to the refined ones (the gauge the corrections drifted
        by, ``poses.align``; the data's frame itself without refinement)."""
        if not (self.refine and self.learn_field):   # (held-out views do not move the field)
            return self.frame
        drift = poses.align(self.given_poses, self.refined_poses())
        return Frame.from_matrix(drift @ self.frame.matrix)

    def save(self, path, step: int) -> None:
        """Write the checkpoint (field, Adam's state, grid, render settings), atomically."""
        self.field.set_params({k: self.opt[k] for k in self.field.params})
        checkpoint.save(path, self.field, step=step, optimizer=self.opt, grid=self.grid,
                        render=dict(self.config.render_settings(), box=self.object_box), frame=self.aligned_frame(),
                        extra=[name for name, on in ((exposure.NAME, self.exposure), (poses.NAME, self.refine)) if on])

    def world_poses(self) -> np.ndarray:
        """(N, 4, 4) the refined poses in the data's coordinates, as the saved field lies."""
        return self.aligned_frame().poses_to_world(self.refined_poses())


# Held-out views against a trained field: the pose lr decays to a tenth (to a hundredth, as in
# training, they stopped short: on a known field at 48x48, 1.2 degrees left of 2 after 150
# steps against 0.2 after 300 at a tenth).
TEST_TIME_LR_END = 0.1


def refine_views(checkpoint_path, split: Split, config: TrainConfig, steps: int, rays: int = 4096,
                 progress: bool = False) -> np.ndarray:
    """(N, 4, 4) the poses of ``split``'s views (the data's coordinates) optimised for ``steps``
    steps of ``rays`` rays against the frozen field of a checkpoint (test-time pose
    refinement, as BARF and nerfstudio evaluate refined fields): each view starts at its
    given pose in the checkpoint's frame, which holds the training poses' alignment."""
    field, meta, grid = checkpoint.load(checkpoint_path)
    split = dataclasses.replace(split, frame=checkpoint.frame_of(meta, checkpoint_path))
    # No penalty on the corrections' size (as BARF refines test views): against a frozen field
    # nothing drifts with the pose, and the training weights, whose pull does not fade at zero,
    # hold a view of a soft field (3 views at 48x48) where it is given.
    config = dataclasses.replace(config, refine_poses=True, exposure=False, pose_from=0.0, iters=steps,
                                 minutes=None, epochs=None, pose_lr_end=TEST_TIME_LR_END,
                                 pose_rotation_penalty=0.0, pose_translation_penalty=0.0)
    trainer = Trainer(config, split, field=field, optimizer=new_optimizer(config), grid=grid, learn_field=False)
    for step in progress_bar(range(steps), desc="refining poses", unit="it", disable=not progress):
        trainer.step(step, step / steps, rays=rays)
    return trainer.world_poses()


def _loss_backward(rgb, target, distortion=None, weight: float = 0.0, regulariser=None, ray_weight=None):
    """(the mean squared error (``mi.Float`` of width 1), evaluated; with ``ray_weight`` each
    ray's squared error averaged over its channels (R,), else None), and the backward pass of
    the MSE plus ``weight`` times the rays' mean ``distortion`` (where given) plus
    ``regulariser`` (width 1, where given). With ``ray_weight`` (R,) (``errormap``'s importance
    weights) the MSE is the weighted mean: an unbiased estimate of the mean over every pixel,
    and the rays' errors are what the map records. The MSE alone is returned as the loss: what
    the log's loss and PSNR report."""
    # (Sums over a known count: dr.mean's element count cannot be recorded when frozen.)
    error = None
    if ray_weight is None:
        mse = dr.sum(dr.square(rgb - target), axis=None) * (1.0 / (3 * dr.width(rgb)))
    else:
        error = dr.square(rgb - target)
        error = (error.x + error.y + error.z) * (1.0 / 3.0)
        mse = dr.sum(error * ray_weight, axis=None) * (1.0 / dr.width(rgb))
    loss = mse
    if distortion is not None and weight:
        loss = mse + dr.sum(distortion, axis=None) * (weight / dr.width(rgb))
    if regulariser is not None:
        loss = loss + regulariser
    # Evaluate the forward pass first: traced together with the backward pass, its
    # values are recomputed inside each backward kernel.
    dr.eval(loss, mse, error)
    # (A batch can miss every occupied cell; then there is no gradient this step.)
    dr.backward(loss, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
    return dr.detach(mse), None if error is None else dr.detach(error)
