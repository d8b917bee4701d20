<?xml version="1.0" encoding="utf-8"?>
<!-- The trained field in the light transport: the lego on a floor under an area light, a mirror
     behind it and a glass sphere in front (scenes/light_transport_stage.xml). With
     transport="path" the field casts its shadow on the floor, shows in the mirror and through
     the glass; -D appearance=lit makes it a medium lit by the scene's light instead of an
     emitter of its photographed light; -D transport=camera renders the camera-only
     composition (the field pasted over the nested path tracer's image: no shadow, no
     reflection). scenes/mesh_light_transport.xml is the same stage with the exported mesh.

       mi-nerf render scenes/nerf_light_transport.xml out.png -D checkpoint=RUN/checkpoint.npz
       mi-nerf render scenes/nerf_light_transport.xml out.png -D checkpoint=... -D appearance=lit
       mi-nerf render scenes/nerf_light_transport.xml out.png -D checkpoint=... -D transport=camera

     (scripts/render_light_transport.py renders them side by side.) -->
<scene version="3.0.0">
  <default name="checkpoint" value="data/runs/lego-200-hash/checkpoint.npz"/>
  <default name="transport" value="path"/>
  <default name="appearance" value="emissive"/>
  <default name="res" value="320"/>
  <default name="spp" value="64"/>
  <integrator type="nerf">
    <string name="checkpoint" value="$checkpoint"/>
    <string name="transport" value="$transport"/>
    <string name="appearance" value="$appearance"/>
    <integer name="max_depth" value="5"/>
    <!-- the lego's lowest point is at z = -0.72 in the field's frame: stand it on the floor z = 0 -->
    <transform name="to_world"><translate z="0.72"/></transform>
  </integrator>
  <include filename="light_transport_stage.xml"/>
</scene>
