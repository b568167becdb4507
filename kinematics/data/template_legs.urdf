<robot name="llt_template_legs">
  <link name="pelvis"/>
  <link name="left_hip_rotation"/>
  <link name="left_hip_abduction"/>
  <link name="left_thigh"/>
  <link name="left_shank"/>
  <link name="left_ankle"/>
  <link name="left_foot"/>
  <link name="right_hip_rotation"/>
  <link name="right_hip_abduction"/>
  <link name="right_thigh"/>
  <link name="right_shank"/>
  <link name="right_ankle"/>
  <link name="right_foot"/>
  <joint name="left_hip_rotation" type="revolute">
    <parent link="pelvis"/>
    <child link="left_hip_rotation"/>
    <origin xyz="0 0.0900000036 -0.0599999987" rpy="0 -0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.785398185" upper="0.785398185" effort="300" velocity="10"/>
  </joint>
  <joint name="left_hip_abduction" type="revolute">
    <parent link="left_hip_rotation"/>
    <child link="left_hip_abduction"/>
    <origin xyz="0 0 0" rpy="0 -0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.52359879" upper="0.785398185" effort="300" velocity="10"/>
  </joint>
  <joint name="left_hip_flexion" type="revolute">
    <parent link="left_hip_abduction"/>
    <child link="left_thigh"/>
    <origin xyz="0 0 0" rpy="0 -0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.52359879" upper="2.09439516" effort="300" velocity="10"/>
  </joint>
  <joint name="left_knee_flexion" type="revolute">
    <parent link="left_thigh"/>
    <child link="left_shank"/>
    <origin xyz="0 0 -0.424134433" rpy="0 -0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.61799383" effort="300" velocity="10"/>
  </joint>
  <joint name="left_ankle_dorsiflexion" type="revolute">
    <parent link="left_shank"/>
    <child link="left_ankle"/>
    <origin xyz="0 0 -0.425865591" rpy="0 -0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.87266463" upper="0.69813168" effort="300" velocity="10"/>
  </joint>
  <joint name="left_ankle_inversion" type="revolute">
    <parent link="left_ankle"/>
    <child link="left_foot"/>
    <origin xyz="0 0 0" rpy="0 -0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.436332315" upper="0.610865235" effort="300" velocity="10"/>
  </joint>
  <joint name="right_hip_rotation" type="revolute">
    <parent link="pelvis"/>
    <child link="right_hip_rotation"/>
    <origin xyz="0 -0.0900000036 -0.0599999987" rpy="0 -0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.785398185" upper="0.785398185" effort="300" velocity="10"/>
  </joint>
  <joint name="right_hip_abduction" type="revolute">
    <parent link="right_hip_rotation"/>
    <child link="right_hip_abduction"/>
    <origin xyz="0 0 0" rpy="0 -0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.52359879" upper="0.785398185" effort="300" velocity="10"/>
  </joint>
  <joint name="right_hip_flexion" type="revolute">
    <parent link="right_hip_abduction"/>
    <child link="right_thigh"/>
    <origin xyz="0 0 0" rpy="0 -0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.52359879" upper="2.09439516" effort="300" velocity="10"/>
  </joint>
  <joint name="right_knee_flexion" type="revolute">
    <parent link="right_thigh"/>
    <child link="right_shank"/>
    <origin xyz="0 0 -0.424134433" rpy="0 -0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.61799383" effort="300" velocity="10"/>
  </joint>
  <joint name="right_ankle_dorsiflexion" type="revolute">
    <parent link="right_shank"/>
    <child link="right_ankle"/>
    <origin xyz="0 0 -0.425865591" rpy="0 -0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.87266463" upper="0.69813168" effort="300" velocity="10"/>
  </joint>
  <joint name="right_ankle_inversion" type="revolute">
    <parent link="right_ankle"/>
    <child link="right_foot"/>
    <origin xyz="0 0 0" rpy="0 -0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.436332315" upper="0.610865235" effort="300" velocity="10"/>
  </joint>
</robot>
