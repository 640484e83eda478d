<!-- For rigs that publish unrectified <camera>/left/image_raw + camera_info (and right/):
     stereo_image_proc's image_proc rectifies each side in a nodelet manager, then bayes_stereo's
     nodelet runs in the same manager (zero-copy).
     roslaunch bayes_stereo bayes_stereo_raw.launch camera:=/stereo rviz:=true -->
<launch>
  <arg name="camera" default="/stereo"/>
  <arg name="model" default="models/fast_probabilistic.pt"/>
  <arg name="num_samples" default="8"/>
  <arg name="num_workers" default="2"/>
  <arg name="approximate_sync" default="false"/>
  <arg name="rviz" default="false"/>

  <group ns="$(arg camera)">
    <node pkg="nodelet" type="nodelet" name="bayes_stereo_manager" args="manager" output="screen"/>
    <!-- image_proc per side: image_raw -> image_rect (and image_rect_color) -->
    <include file="$(find image_proc)/launch/image_proc.launch" ns="left">
      <arg name="manager" value="$(arg camera)/bayes_stereo_manager"/>
    </include>
    <include file="$(find image_proc)/launch/image_proc.launch" ns="right">
      <arg name="manager" value="$(arg camera)/bayes_stereo_manager"/>
    </include>
  </group>

  <include file="$(find bayes_stereo)/launch/bayes_stereo.launch">
    <arg name="camera" value="$(arg camera)"/>
    <arg name="manager" value="$(arg camera)/bayes_stereo_manager"/>
    <arg name="model" value="$(arg model)"/>
    <arg name="num_samples" value="$(arg num_samples)"/>
    <arg name="num_workers" value="$(arg num_workers)"/>
    <arg name="approximate_sync" value="$(arg approximate_sync)"/>
    <arg name="rviz" value="$(arg rviz)"/>
  </include>
</launch>
