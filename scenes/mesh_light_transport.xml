<?xml version="1.0" encoding="utf-8"?>
<!-- The showcase's stage (scenes/light_transport_stage.xml) with the field's exported mesh in
     place of the field, path traced by Mitsuba: what `mi-nerf export RUN mesh.ply` gives a
     scene, to compare with scenes/nerf_light_transport.xml. The mesh's vertex colours (the
     field's linear colour) are its diffuse albedo.

       mi-nerf export RUN mesh.ply
       mi-nerf render scenes/mesh_light_transport.xml out.png -D mesh=mesh.ply -->
<scene version="3.0.0">
  <default name="mesh" value="data/runs/lego-200-hash/mesh.ply"/>
  <default name="res" value="320"/>
  <default name="spp" value="64"/>
  <integrator type="path"><integer name="max_depth" value="5"/></integrator>
  <shape type="ply">
    <string name="filename" value="$mesh"/>
    <!-- as the field: its data's coordinates, stood on the floor -->
    <transform name="to_world"><translate z="0.72"/></transform>
    <bsdf type="diffuse">
      <texture type="mesh_attribute" name="reflectance"><string name="name" value="vertex_color"/></texture>
    </bsdf>
  </shape>
  <include filename="light_transport_stage.xml"/>
</scene>
