<launch>
  <!-- flash_ros predictor. Autoware wiring (input_type:=autoware):
       input_objects:=/perception/object_recognition/tracking/objects
       output_predicted_objects:=/perception/object_recognition/objects -->
  <arg name="node_name" default="predictor" description="name of the node"/>
  <arg name="namespace" default="" description="namespace of the node"/>
  <arg name="params_file" default="$(find-pkg-share flash_ros)/config/predictor.yaml"
       description="ROS 2 params file (keyed /**:)"/>
  <arg name="site" default="us101" description="bundled map us101 | i80, used when map_path is empty"/>
  <arg name="map_path" default="''" description="Lanelet2 (.osm) or OpenDRIVE (.xodr) map in the stack's map frame; empty = the bundled map of site"/>
  <arg name="map_frame" default="map" description="frame id of the map and of the input"/>
  <arg name="input_type" default="table" description="table (PointCloud2 object table) | flash (flash_msgs/TrackedObjects) | autoware (TrackedObjects)"/>
  <arg name="input_queue" default="latest" description="latest (live) | all (replay, evaluation)"/>
  <arg name="use_sim_time" default="false" description="use /clock (bag replay)"/>
  <arg name="input_objects" default="~/input/objects" description="input topic"/>
  <arg name="output_objects" default="~/output/objects" description="flash_msgs/PredictedAgents"/>
  <arg name="output_predictions" default="~/output/predictions" description="PointCloud2 prediction table"/>
  <arg name="output_predicted_objects" default="~/output/predicted_objects"
       description="autoware_perception_msgs/PredictedObjects"/>
  <arg name="output_markers" default="~/output/markers" description="visualization_msgs/MarkerArray"/>

  <node pkg="flash_ros" exec="predictor" name="$(var node_name)" namespace="$(var namespace)" output="screen">
    <param from="$(var params_file)"/>
    <param name="site" value="$(var site)"/>
    <param name="map_path" value="$(var map_path)"/>
    <param name="map_frame" value="$(var map_frame)"/>
    <param name="input_type" value="$(var input_type)"/>
    <param name="input_queue" value="$(var input_queue)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
    <remap from="~/input/objects" to="$(var input_objects)"/>
    <remap from="~/output/objects" to="$(var output_objects)"/>
    <remap from="~/output/predictions" to="$(var output_predictions)"/>
    <remap from="~/output/predicted_objects" to="$(var output_predicted_objects)"/>
    <remap from="~/output/markers" to="$(var output_markers)"/>
  </node>
</launch>
