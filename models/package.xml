<?xml version="1.0"?>
<!-- Makes this folder the package `shunjun_drake` of Drake's package:// URIs:
     PackageMap.AddPackageXml(models_dir() / "package.xml") or, for Drake's own
     tools, ROS_PACKAGE_PATH pointing here. Drake reads only the name. -->
<package format="2">
  <name>shunjun_drake</name>
  <version>0.1.0</version>
  <description>Shunjun's arm, stand, camera and opponent as SDFormat models</description>
</package>
