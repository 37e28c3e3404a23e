<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>grasp_cell_interfaces</name>
  <version>0.1.0</version>
  <description>The grasp_cell policy's interfaces for any cell: srv/GetActionCandidates (the policy's ranked
    grasp and push actions for a state), msg/ActionCandidate (one of them) and msg/ActionOutcome (what an executor
    did with one and what came of it, which the policy learns from).</description>
  <maintainer email="dev@grasp-cell.invalid">grasp_cell developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>nav_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
