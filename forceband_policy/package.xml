<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>forceband_policy</name>
  <version>0.1.0</version>
  <description>Flow-matching transformer policy predicting 50-step action chunks [p; r6D; g; f].</description>
  <maintainer email="maintainers@forceband.dev">ForceBand maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>forceband_driver</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
