<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mt_run</name>
  <version>0.1.0</version>
  <description>Run machinery: parameters, launcher, the pure loop, the run folder and summary, optima, plots, recording, benchmarks, the peer method, sweeps, the report.</description>
  <maintainer email="dev@motion-templates.invalid">Motion Templates developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>mt_msgs</exec_depend>
  <exec_depend>mt_ros</exec_depend>
  <exec_depend>mt_sim</exec_depend>
  <exec_depend>mt_executor</exec_depend>
  <exec_depend>mt_learner</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
