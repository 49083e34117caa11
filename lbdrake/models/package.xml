<?xml version="1.0"?>
<!-- Lets Drake resolve package://lbdrake/... to this folder. -->
<package format="2">
  <name>lbdrake</name>
  <version>0.1.0</version>
  <description>SDFormat worlds and vehicles for lbdrake.</description>
  <maintainer email="dev@lbdrake.invalid">lbdrake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
