<?xml version="1.0" encoding="utf-8"?>
<!-- A trained field rendered by Mitsuba through the nerf integrator, from a camera none of the
     training views had, with the sky environment seen through the field as the background.

       mi-nerf render scenes/nerf_example.xml out.png -D checkpoint=data/runs/lego-200-hash/checkpoint.npz
-->
<scene version="3.0.0">
  <default name="checkpoint" value="data/runs/lego-200-hash/checkpoint.npz"/>
  <default name="res" value="320"/>
  <integrator type="nerf">
    <string name="checkpoint" value="$checkpoint"/>
    <string name="background" value="environment"/>
  </integrator>
  <emitter type="envmap">
    <string name="filename" value="sky.exr"/>
    <transform name="to_world"><rotate x="1" angle="90"/></transform>
  </emitter>
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <float name="near_clip" value="0.0001"/>
    <transform name="to_world"><lookat origin="-2.9, 2.1, 0.6" target="0, 0, -0.15" up="0, 0, 1"/></transform>
    <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
    <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
      <string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
  </sensor>
</scene>
