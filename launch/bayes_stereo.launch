<!-- bayes_stereo beside a stereo driver that publishes rectified images:
       <camera>/left/image_rect_color (or image_rect), <camera>/left/camera_info, <camera>/right/..
     roslaunch bayes_stereo bayes_stereo.launch camera:=/stereo max_pending:=2 rviz:=true
     Outputs appear in the same namespace: <camera>/disparity, <camera>/depth/image_rect, ...
     Parameters, later ones winning: config/default.yaml, then params_file (a YAML of the same
     keys), then every argument below that is given (each node parameter of config/default.yaml
     is one). A relative camera (stereo, the default) is resolved in the enclosing namespace:
     included under <group ns="robot1">, the node runs in /robot1/stereo; an absolute one
     (/stereo) is used as given. -->
<launch>
  <arg name="camera" default="stereo" doc="namespace of the stereo camera (holds left/, right/); relative: in the enclosing namespace"/>
  <arg name="params_file" default="" doc="YAML of node parameters loaded over config/default.yaml"/>
  <arg name="model" default="" doc="checkpoint (absolute or package-relative) or random:variant:preset (empty: params_file / config/default.yaml)"/>
  <arg name="num_samples" default="" doc="T: Monte-Carlo samples per frame (empty: params_file / config/default.yaml)"/>
  <arg name="num_workers" default="" doc="W: threads sharing a frame's samples (empty: params_file / config/default.yaml)"/>
  <arg name="threads_per_worker" default="" doc="intra-op threads of each worker (empty: params_file / config/default.yaml)"/>
  <arg name="frames_in_flight" default="" doc="frames processed at once, each with its own threads; published in order (empty: params_file / config/default.yaml)"/>
  <arg name="seed" default="" doc="base seed of the sample streams (empty: params_file / config/default.yaml)"/>
  <arg name="approximate_sync" default="" doc="ApproximateTime instead of ExactTime (empty: params_file / config/default.yaml)"/>
  <arg name="image_topic" default="" doc="image under left/ and right/: auto (image_rect_color when advertised, else image_rect) or a name (empty: params_file / config/default.yaml)"/>
  <arg name="bf16_3d" default="" doc="3D convolutions in bfloat16: faster, ~0.07 px from float (empty: params_file / config/default.yaml)"/>
  <arg name="queue_size" default="" doc="synchroniser queue (messages) (empty: params_file / config/default.yaml)"/>
  <arg name="publish_queue_size" default="" doc="outgoing queue per output topic (messages) (empty: params_file / config/default.yaml)"/>
  <arg name="hints" default="" doc="guided models: sgbm or none (empty: params_file / config/default.yaml)"/>
  <arg name="mc_sampling" default="" doc="MC draws: independent or antithetic (empty: params_file / config/default.yaml)"/>
  <arg name="uncertainty_mode" default="" doc="mc (T samples) or propagation (one pass; empty: params_file / config/default.yaml)"/>
  <arg name="max_pending" default="" doc="frames waiting for the worker (newest replaces oldest) (empty: params_file / config/default.yaml)"/>
  <arg name="input_scale" default="" doc="(0, 1]: scale of the pair before the network (empty: params_file / config/default.yaml)"/>
  <arg name="max_input_pixels" default="" doc="pixel budget of the network input (0 = none) (empty: params_file / config/default.yaml)"/>
  <arg name="upsampling" default="" doc="joint_bilateral or bilinear: how the outputs reach the input size (empty: params_file / config/default.yaml)"/>
  <arg name="softargmin_window" default="" doc="head levels of the inference soft-argmin window (-1 = the checkpoint's, 0 = off) (empty: params_file / config/default.yaml)"/>
  <arg name="sgbm_fusion" default="" doc="true or false: fuse the outputs with SGBM's checked disparity at the input's size (empty: params_file / config/default.yaml)"/>
  <arg name="fusion_measurement_variance" default="" doc="px^2 of SGBM's checked disparity in the fusion (empty: params_file / config/default.yaml)"/>
  <arg name="max_sigma" default="" doc="px: the confident outputs drop pixels whose sigma exceeds this (empty: params_file / config/default.yaml)"/>
  <arg name="viz_auto_range" default="" doc="viz/*: running-percentile colour ranges instead of the fixed ones (empty: params_file / config/default.yaml)"/>
  <arg name="viz_disparity_min" default="" doc="px (empty: params_file / config/default.yaml)"/>
  <arg name="viz_disparity_max" default="" doc="px; 0 = the model's range (empty: params_file / config/default.yaml)"/>
  <arg name="viz_aleatoric_std_max" default="" doc="px (empty: params_file / config/default.yaml)"/>
  <arg name="viz_epistemic_std_max" default="" doc="px (empty: params_file / config/default.yaml)"/>
  <arg name="diagnostic_period" default="" doc="s between /diagnostics updates (empty: params_file / config/default.yaml)"/>
  <arg name="max_stamp_skew" default="" doc="s: approximate_sync drops left/right sets further apart, 0 = no limit (empty: params_file / config/default.yaml)"/>
  <arg name="error_throttle" default="" doc="s between logs of one input problem (empty: params_file / config/default.yaml)"/>
  <arg name="online_adaptation" default="" doc="adapt the weights online, guarded (empty: params_file / config/default.yaml)"/>
  <arg name="adaptation_period" default="" doc="processed frames per adaptation step (empty: params_file / config/default.yaml)"/>
  <arg name="adapted_model_path" default="" doc="where ~save_adapted_model writes, resumed from when present (empty: params_file / config/default.yaml)"/>
  <arg name="image_transport" default="raw"/>
  <arg name="rviz" default="false" doc="start rviz with rviz/bayes_stereo.rviz"/>
  <arg name="manager" default="" doc="load into this nodelet manager instead of a standalone node"/>
  <arg name="process_wide_cpu_settings" default="false" doc="with manager: let the nodelet tune malloc and OpenBLAS for the whole manager process (DEVELOPERS.md; ~4x faster frames)"/>
  <arg name="required" default="true" doc="stop the launch when the standalone node exits"/>
  <arg name="omp_wait_policy" default="passive" doc="standalone node: OpenMP threads waiting for work sleep (passive) or spin (active). Passive: propagation frames ~32% faster beside another busy process, up to ~16% slower on an idle machine (docs/history/2026-12-benchmarks-zen5.md). With manager: set OMP_WAIT_POLICY on the manager process"/>
  <!-- As given (relative or absolute), without a trailing slash ('stereo/' -> 'stereo'). -->
  <arg name="ns" value="$(eval ('/' if camera.startswith('/') else '') + camera.strip('/'))"/>

  <group ns="$(arg ns)">
    <!-- The node's private parameters (~), one set for both ways of running it. -->
    <rosparam command="load" ns="bayes_stereo" file="$(find bayes_stereo)/config/default.yaml"/>
    <rosparam if="$(eval params_file != '')" command="load" ns="bayes_stereo"
              file="$(arg params_file)"/>
    <param name="bayes_stereo/process_wide_cpu_settings" type="bool" value="$(arg process_wide_cpu_settings)"/>
    <param if="$(eval model != '')" name="bayes_stereo/model" type="str" value="$(arg model)"/>
    <param if="$(eval num_samples != '')" name="bayes_stereo/num_samples" type="int" value="$(arg num_samples)"/>
    <param if="$(eval num_workers != '')" name="bayes_stereo/num_workers" type="int" value="$(arg num_workers)"/>
    <param if="$(eval threads_per_worker != '')" name="bayes_stereo/threads_per_worker" type="int" value="$(arg threads_per_worker)"/>
    <param if="$(eval frames_in_flight != '')" name="bayes_stereo/frames_in_flight" type="int" value="$(arg frames_in_flight)"/>
    <param if="$(eval seed != '')" name="bayes_stereo/seed" type="int" value="$(arg seed)"/>
    <param if="$(eval approximate_sync != '')" name="bayes_stereo/approximate_sync" type="bool" value="$(arg approximate_sync)"/>
    <param if="$(eval image_topic != '')" name="bayes_stereo/image_topic" type="str" value="$(arg image_topic)"/>
    <param if="$(eval bf16_3d != '')" name="bayes_stereo/bf16_3d" type="bool" value="$(arg bf16_3d)"/>
    <param if="$(eval queue_size != '')" name="bayes_stereo/queue_size" type="int" value="$(arg queue_size)"/>
    <param if="$(eval publish_queue_size != '')" name="bayes_stereo/publish_queue_size" type="int" value="$(arg publish_queue_size)"/>
    <param if="$(eval max_pending != '')" name="bayes_stereo/max_pending" type="int" value="$(arg max_pending)"/>
    <param if="$(eval hints != '')" name="bayes_stereo/hints" type="str" value="$(arg hints)"/>
    <param if="$(eval mc_sampling != '')" name="bayes_stereo/mc_sampling" type="str" value="$(arg mc_sampling)"/>
    <param if="$(eval uncertainty_mode != '')" name="bayes_stereo/uncertainty_mode" type="str" value="$(arg uncertainty_mode)"/>
    <param if="$(eval input_scale != '')" name="bayes_stereo/input_scale" type="double" value="$(arg input_scale)"/>
    <param if="$(eval max_input_pixels != '')" name="bayes_stereo/max_input_pixels" type="int" value="$(arg max_input_pixels)"/>
    <param if="$(eval upsampling != '')" name="bayes_stereo/upsampling" type="str" value="$(arg upsampling)"/>
    <param if="$(eval softargmin_window != '')" name="bayes_stereo/softargmin_window" type="int" value="$(arg softargmin_window)"/>
    <param if="$(eval sgbm_fusion != '')" name="bayes_stereo/sgbm_fusion" type="bool" value="$(arg sgbm_fusion)"/>
    <param if="$(eval fusion_measurement_variance != '')" name="bayes_stereo/fusion_measurement_variance" type="double" value="$(arg fusion_measurement_variance)"/>
    <param if="$(eval max_sigma != '')" name="bayes_stereo/max_sigma" type="double" value="$(arg max_sigma)"/>
    <param if="$(eval viz_auto_range != '')" name="bayes_stereo/viz_auto_range" type="bool" value="$(arg viz_auto_range)"/>
    <param if="$(eval viz_disparity_min != '')" name="bayes_stereo/viz_disparity_min" type="double" value="$(arg viz_disparity_min)"/>
    <param if="$(eval viz_disparity_max != '')" name="bayes_stereo/viz_disparity_max" type="double" value="$(arg viz_disparity_max)"/>
    <param if="$(eval viz_aleatoric_std_max != '')" name="bayes_stereo/viz_aleatoric_std_max" type="double" value="$(arg viz_aleatoric_std_max)"/>
    <param if="$(eval viz_epistemic_std_max != '')" name="bayes_stereo/viz_epistemic_std_max" type="double" value="$(arg viz_epistemic_std_max)"/>
    <param if="$(eval diagnostic_period != '')" name="bayes_stereo/diagnostic_period" type="double" value="$(arg diagnostic_period)"/>
    <param if="$(eval error_throttle != '')" name="bayes_stereo/error_throttle" type="double" value="$(arg error_throttle)"/>
    <param if="$(eval online_adaptation != '')" name="bayes_stereo/online_adaptation" type="bool" value="$(arg online_adaptation)"/>
    <param if="$(eval adaptation_period != '')" name="bayes_stereo/adaptation_period" type="int" value="$(arg adaptation_period)"/>
    <param if="$(eval adapted_model_path != '')" name="bayes_stereo/adapted_model_path" type="str" value="$(arg adapted_model_path)"/>
    <param if="$(eval max_stamp_skew != '')" name="bayes_stereo/max_stamp_skew" type="double" value="$(arg max_stamp_skew)"/>
    <param name="bayes_stereo/image_transport" value="$(arg image_transport)"/>

    <node if="$(eval manager == '')" pkg="bayes_stereo" type="bayes_stereo_node" name="bayes_stereo"
          output="screen" required="$(arg required)">
      <!-- read by libgomp when the process starts: a node parameter would come too late -->
      <env name="OMP_WAIT_POLICY" value="$(arg omp_wait_policy)"/>
    </node>
    <node unless="$(eval manager == '')" pkg="nodelet" type="nodelet" name="bayes_stereo"
          args="load bayes_stereo/disparity $(arg manager)" output="screen"/>
  </group>

  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="bayes_stereo_rviz"
        args="-d $(find bayes_stereo)/rviz/bayes_stereo.rviz">
    <!-- the .rviz file shows /stereo/...: follow the camera namespace (a relative one resolves in
         the namespace of this node, the enclosing one, as the group's does) -->
    <remap from="/stereo/viz/overview" to="$(arg ns)/viz/overview"/>
    <remap from="/stereo/points2" to="$(arg ns)/points2"/>
  </node>
</launch>
