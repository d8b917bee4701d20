<?xml version="1.0" encoding="utf-8"?>
<!-- A capture's field relit in the light-transport stage (scenes/light_transport_stage.xml): the
     test captures' room (tests/captures.py: a ball and a box on a table, Y-up, the table's foot
     at (3, 0.65, -2) in the capture's coordinates, its top 1.2 x 0.8 m) cropped to the table
     and what stands on it, turned Z-up and doubled in size, so that it stands on the stage's
     floor under its area light, before its mirror and behind its glass sphere. With
     appearance="lit" and a checkpoint trained with `mi-nerf train D RUN --materials`, its learned
     albedo is lit by the stage's light; emissive, it shows the room's light it was photographed in.

       mi-nerf render scenes/capture_light_transport.xml out.png -D checkpoint=RUN/checkpoint.npz -D appearance=lit

     (scripts/render_capture_relit.py renders both side by side.) -->
<scene version="3.0.0">
  <default name="checkpoint" value="data/runs/capture/checkpoint.npz"/>
  <default name="appearance" value="lit"/>
  <default name="res" value="320"/>
  <default name="spp" value="64"/>
  <integrator type="nerf">
    <string name="checkpoint" value="$checkpoint"/>
    <string name="transport" value="path"/>
    <string name="appearance" value="$appearance"/>
    <integer name="max_depth" value="5"/>
    <!-- the table and what stands on it, in the stage's coordinates (the room's walls and floor cut away) -->
    <string name="crop" value="-1.3 -0.9 0.02 1.3 0.9 1.0"/>
    <transform name="to_world"><translate x="-3" y="-0.65" z="2"/><rotate x="1" angle="90"/><scale value="2"/></transform>
  </integrator>
  <include filename="light_transport_stage.xml"/>
</scene>
