<?xml version="1.0" encoding="utf-8"?>
<!-- The same stage as nerf_in_scene.xml with the field exported as a mesh (mi-nerf export RUN lego.ply):
     now ordinary geometry, path traced under the sky, with shadows on the floor and in the gold sphere.

       mi-nerf export data/runs/lego-200-hash lego.ply
       mi-nerf render scenes/mesh_in_scene.xml out.png -D mesh=$PWD/lego.ply -->
<scene version="3.0.0">
  <default name="mesh" value="lego.ply"/>
  <default name="res" value="320"/>
  <default name="spp" value="64"/>
  <integrator type="path"><integer name="max_depth" value="6"/></integrator>
  <emitter type="envmap">
    <string name="filename" value="sky.exr"/>
    <transform name="to_world"><rotate x="1" angle="90"/></transform>
  </emitter>
  <shape type="ply">
    <string name="filename" value="$mesh"/>
    <!-- the field's frame, placed as in nerf_in_scene.xml -->
    <transform name="to_world"><translate z="0.72"/></transform>
    <bsdf type="diffuse">
      <texture type="mesh_attribute" name="reflectance"><string name="name" value="vertex_color"/></texture>
    </bsdf>
  </shape>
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
