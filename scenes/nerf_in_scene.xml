<?xml version="1.0" encoding="utf-8"?>
<!-- The trained field placed in a Mitsuba scene: the lego standing on a floor, a sphere partly in
     front of it, lit by the sky. The nerf integrator integrates the field along each camera ray up
     to the first shape and adds what the nested path tracer sees there, weighted by the field's
     transmittance: the sphere hides the field, the field hides the floor behind it.

       mi-nerf render scenes/nerf_in_scene.xml out.png -D checkpoint=data/runs/lego-200-hash/checkpoint.npz

     The field's light is baked in (it shades as it was photographed) and it casts no shadow; the
     exported mesh does (scenes/mesh_in_scene.xml, from `mi-nerf export RUN lego.ply`). -->
<scene version="3.0.0">
  <default name="checkpoint" value="data/runs/lego-200-hash/checkpoint.npz"/>
  <default name="res" value="320"/>
  <default name="spp" value="32"/>
  <integrator type="nerf">
    <string name="checkpoint" value="$checkpoint"/>
    <!-- the lego's lowest point is at z = -0.72 in the field's frame: stand it on the floor z = 0 -->
    <transform name="to_world"><translate z="0.72"/></transform>
    <integrator type="path" name="surfaces"><integer name="max_depth" value="6"/></integrator>
  </integrator>
  <emitter type="envmap">
    <string name="filename" value="sky.exr"/>
    <transform name="to_world"><rotate x="1" angle="90"/></transform>
  </emitter>
  <shape type="rectangle">
    <transform name="to_world"><scale value="8"/></transform>
    <bsdf type="diffuse">
      <texture type="checkerboard" name="reflectance">
        <rgb name="color0" value="0.45, 0.45, 0.47"/><rgb name="color1" value="0.3, 0.3, 0.32"/>
        <transform name="to_uv"><scale value="8"/></transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="sphere">
    <point name="center" value="1.9, -1.1, 0.45"/><float name="radius" value="0.45"/>
    <bsdf type="roughconductor"><string name="material" value="Au"/><float name="alpha" value="0.15"/></bsdf>
  </shape>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="5.2, -3.4, 2.4" target="0, 0, 0.55" up="0, 0, 1"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
      <string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
  </sensor>
</scene>
