<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>taksie_learning</name>
  <version>0.1.0</version>
  <description>The learned parts every TaKSIE node shares, ROS-free: checkpoints (config.json + model.safetensors), episodes decoded from bags, the progress representation M (in-domain time-contrastive encoder, R3M and LIV loaders) and ground-truth subgoal selection.</description>
  <maintainer email="taksie@example.org">TaKSIE developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>taksie_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- torch, torchvision, safetensors, statsmodels, matplotlib, tqdm come from PyPI (requirements.txt). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
