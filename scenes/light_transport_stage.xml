<?xml version="1.0" encoding="utf-8"?>
<!-- The stage of the light-transport showcase, included by scenes/nerf_light_transport.xml (the
     field) and scenes/mesh_light_transport.xml (the field's exported mesh): a checkered floor
     under an area light and a dim sky, a mirror behind the object, a glass sphere in front, the
     camera ($res x $res, $spp samples per pixel). The object stands at the origin on z = 0. -->
<scene version="3.0.0">
  <emitter type="constant"><rgb name="radiance" value="0.12"/></emitter>
  <shape type="rectangle">
    <transform name="to_world"><scale value="1.2"/><rotate x="1" angle="180"/><translate x="1.5" y="-1.2" z="4.5"/></transform>
    <emitter type="area"><rgb name="radiance" value="14"/></emitter>
  </shape>
  <shape type="rectangle">
    <transform name="to_world"><scale value="8"/></transform>
    <bsdf type="diffuse">
      <texture type="checkerboard" name="reflectance">
        <rgb name="color0" value="0.45, 0.45, 0.47"/><rgb name="color1" value="0.3, 0.3, 0.32"/>
        <transform name="to_uv"><scale value="4"/></transform>
      </texture>
    </bsdf>
  </shape>
  <shape type="rectangle">  <!-- the mirror, behind the lego, turned toward the camera -->
    <transform name="to_world"><scale x="1.4" y="1.0"/><rotate x="1" angle="-90"/><rotate z="1" angle="-146"/>
      <translate x="-1.0" y="2.5" z="1.0"/></transform>
    <bsdf type="conductor"/>
  </shape>
  <shape type="sphere">  <!-- the glass sphere, in front -->
    <point name="center" value="2.0, -1.0, 0.45"/><float name="radius" value="0.45"/>
    <bsdf type="dielectric"/>
  </shape>
  <sensor type="perspective">
    <float name="fov" value="42"/>
    <transform name="to_world"><lookat origin="5.2, -3.4, 2.4" target="-0.3, 0.3, 0.8" up="0, 0, 1"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
      <string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
  </sensor>
</scene>
