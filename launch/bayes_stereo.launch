<!-- bayes_stereo beside a stereo driver that publishes rectified images:
       <camera>/left/image_rect, <camera>/left/camera_info, <camera>/right/image_rect, ...
     roslaunch bayes_stereo bayes_stereo.launch camera:=/stereo model:=... num_samples:=8 rviz:=true
     Outputs appear in the same namespace: <camera>/disparity, <camera>/epistemic_variance, ... -->
<launch>
  <arg name="camera" default="/stereo" doc="namespace of the stereo camera (holds left/, right/)"/>
  <arg name="model" default="models/fast_probabilistic.pt"
       doc="checkpoint (absolute or package-relative) or random:variant:preset"/>
  <arg name="num_samples" default="8" doc="T: Monte-Carlo samples per frame"/>
  <arg name="num_workers" default="2" doc="W: threads sharing a frame's samples"/>
  <arg name="threads_per_worker" default="1"/>
  <arg name="approximate_sync" default="false"/>
  <arg name="max_pending" default="1"/>
  <arg name="image_transport" default="raw"/>
  <arg name="rviz" default="false" doc="start rviz with rviz/bayes_stereo.rviz"/>
  <arg name="manager" default="" doc="load into this nodelet manager instead of a standalone node"/>

  <group ns="$(arg camera)">
    <node if="$(eval manager == '')" pkg="bayes_stereo" type="bayes_stereo_node" name="bayes_stereo"
          output="screen" required="true">
      <rosparam command="load" file="$(find bayes_stereo)/config/default.yaml"/>
      <param name="model" value="$(arg model)"/>
      <param name="num_samples" value="$(arg num_samples)"/>
      <param name="num_workers" value="$(arg num_workers)"/>
      <param name="threads_per_worker" value="$(arg threads_per_worker)"/>
      <param name="approximate_sync" value="$(arg approximate_sync)"/>
      <param name="max_pending" value="$(arg max_pending)"/>
      <param name="image_transport" value="$(arg image_transport)"/>
    </node>
    <node unless="$(eval manager == '')" pkg="nodelet" type="nodelet" name="bayes_stereo"
          args="load bayes_stereo/disparity $(arg manager)" output="screen">
      <rosparam command="load" file="$(find bayes_stereo)/config/default.yaml"/>
      <param name="model" value="$(arg model)"/>
      <param name="num_samples" value="$(arg num_samples)"/>
      <param name="num_workers" value="$(arg num_workers)"/>
      <param name="threads_per_worker" value="$(arg threads_per_worker)"/>
      <param name="approximate_sync" value="$(arg approximate_sync)"/>
      <param name="max_pending" value="$(arg max_pending)"/>
      <param name="image_transport" value="$(arg image_transport)"/>
    </node>
  </group>

  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="bayes_stereo_rviz"
        args="-d $(find bayes_stereo)/rviz/bayes_stereo.rviz">
    <!-- the .rviz file shows /stereo/...: follow the camera namespace -->
    <remap from="/stereo/left/image_rect" to="$(arg camera)/left/image_rect"/>
    <remap from="/stereo/viz/disparity" to="$(arg camera)/viz/disparity"/>
    <remap from="/stereo/viz/aleatoric_std" to="$(arg camera)/viz/aleatoric_std"/>
    <remap from="/stereo/viz/epistemic_std" to="$(arg camera)/viz/epistemic_std"/>
    <remap from="/stereo/points2" to="$(arg camera)/points2"/>
  </node>
</launch>
