<!-- Plays a stereo bag (e.g. one written by make_bag) through bayes_stereo under sim time.
     roslaunch bayes_stereo play_bag.launch bag:=/tmp/stereo.bag rate:=1.0 rviz:=true -->
<launch>
  <arg name="bag" doc="absolute path of the bag"/>
  <arg name="rate" default="1.0" doc="playback rate (rosbag play -r)"/>
  <arg name="camera" default="/stereo" doc="namespace of the images in the bag"/>
  <!-- empty: config/default.yaml's value -->
  <arg name="model" default=""/>
  <arg name="num_samples" default=""/>
  <arg name="num_workers" default=""/>
  <arg name="frames_in_flight" default=""/>
  <arg name="max_pending" default=""/>
  <arg name="hints" default=""/>
  <arg name="mc_sampling" default=""/>
  <arg name="uncertainty_mode" default=""/>
  <arg name="loop" default="false"/>
  <arg name="rviz" default="true"/>
  <arg name="start_delay" default="3.0" doc="s before playing, so the model is loaded"/>

  <param name="use_sim_time" value="true"/>
  <node pkg="rosbag" type="play" name="bag_player" output="screen" required="true"
        args="--clock --delay=$(arg start_delay) -r $(arg rate) $(eval '--loop' if loop else '') $(arg bag)"/>

  <include file="$(find bayes_stereo)/launch/bayes_stereo.launch">
    <arg name="camera" value="$(arg camera)"/>
    <arg name="model" value="$(arg model)"/>
    <arg name="num_samples" value="$(arg num_samples)"/>
    <arg name="num_workers" value="$(arg num_workers)"/>
    <arg name="frames_in_flight" value="$(arg frames_in_flight)"/>
    <arg name="max_pending" value="$(arg max_pending)"/>
    <arg name="hints" value="$(arg hints)"/>
    <arg name="mc_sampling" value="$(arg mc_sampling)"/>
    <arg name="uncertainty_mode" value="$(arg uncertainty_mode)"/>
    <arg name="rviz" value="$(arg rviz)"/>
  </include>
</launch>
