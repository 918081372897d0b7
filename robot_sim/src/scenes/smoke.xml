<!-- Smoke scene: a red and a blue object on a table, seen by two fixed cameras.
     Used to check rendering, blob tracking and projection end to end. -->
<mujoco model="smoke">
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0" offsamples="0" numslices="12"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <worldbody>
    <light name="top" pos="0 0 2" dir="0 0 -1" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="table" type="box" pos="0 0 -0.02" size="0.6 0.6 0.02" rgba="0.75 0.75 0.72 1"/>
    <body name="red_peg" mocap="true" pos="0.08 -0.05 0.12">
      <geom name="red_peg" type="sphere" size="0.025" rgba="0.9 0.05 0.05 1" contype="0" conaffinity="0"/>
    </body>
    <body name="blue_top" mocap="true" pos="-0.06 0.07 0.05">
      <geom name="blue_top" type="cylinder" size="0.03 0.01" rgba="0.05 0.1 0.9 1" contype="0" conaffinity="0"/>
    </body>
    <camera name="cam1" pos="0.9 0.0 0.45" xyaxes="0 1 0 -0.45 0 0.9" fovy="40"/>
    <camera name="cam2" pos="0.0 0.9 0.45" xyaxes="-1 0 0 0 -0.45 0.9" fovy="40"/>
  </worldbody>
</mujoco>
