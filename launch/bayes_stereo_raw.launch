<!-- For rigs that publish unrectified <camera>/left/image_raw + camera_info (and right/):
     image_proc rectifies each side in a nodelet manager, then bayes_stereo's nodelet runs in the
     same manager (zero-copy).
     roslaunch bayes_stereo bayes_stereo_raw.launch camera:=/stereo rviz:=true
     Every node parameter of config/default.yaml is an argument (empty: params_file, then
     config/default.yaml), as in bayes_stereo.launch. A relative camera (stereo, the default) is
     resolved in the enclosing namespace (under <group ns="robot1">: /robot1/stereo); an absolute
     one is used as given. -->
<launch>
  <arg name="camera" default="stereo" doc="namespace of the stereo camera (holds left/, right/); relative: in the enclosing namespace"/>
  <arg name="params_file" default="" doc="YAML of node parameters loaded over config/default.yaml"/>
  <arg name="model" default="" doc="checkpoint (absolute or package-relative) or random:variant:preset"/>
  <arg name="num_samples" default="" doc="T: Monte-Carlo samples per frame"/>
  <arg name="num_workers" default="" doc="W: threads sharing a frame's samples"/>
  <arg name="threads_per_worker" default="" doc="intra-op threads of each worker"/>
  <arg name="frames_in_flight" default="" doc="frames processed at once, each with its own threads; published in order"/>
  <arg name="seed" default="" doc="base seed of the sample streams"/>
  <arg name="approximate_sync" default="" doc="ApproximateTime instead of ExactTime"/>
  <arg name="image_topic" default="" doc="image under left/ and right/: auto (image_rect_color when advertised, else image_rect) or a name"/>
  <arg name="bf16_3d" default="" doc="3D convolutions in bfloat16 (faster, ~0.07 px from float)"/>
  <arg name="queue_size" default="" doc="synchroniser queue (messages)"/>
  <arg name="publish_queue_size" default="" doc="outgoing queue per output topic (messages)"/>
  <arg name="max_pending" default="" doc="frames waiting for the worker (newest replaces oldest)"/>
  <arg name="hints" default="" doc="guided models: sgbm or none"/>
  <arg name="mc_sampling" default="" doc="MC draws: independent or antithetic"/>
  <arg name="uncertainty_mode" default="" doc="mc or propagation"/>
  <arg name="input_scale" default="" doc="(0, 1]: scale of the pair before the network"/>
  <arg name="max_input_pixels" default="" doc="pixel budget of the network input (0 = none)"/>
  <arg name="upsampling" default="" doc="joint_bilateral or bilinear: how the outputs reach the input size"/>
  <arg name="softargmin_window" default="" doc="head levels of the inference soft-argmin window (-1 = the checkpoint's, 0 = off)"/>
  <arg name="sgbm_fusion" default="" doc="true or false: fuse the outputs with SGBM's checked disparity at the input's size"/>
  <arg name="fusion_measurement_variance" default="" doc="px^2 of SGBM's checked disparity in the fusion"/>
  <arg name="max_sigma" default="" doc="px: the confident outputs drop pixels whose sigma exceeds this"/>
  <arg name="viz_auto_range" default="" doc="viz/*: running-percentile colour ranges instead of the fixed ones"/>
  <arg name="viz_disparity_min" default="" doc="px"/>
  <arg name="viz_disparity_max" default="" doc="px; 0 = the model's range"/>
  <arg name="viz_aleatoric_std_max" default="" doc="px"/>
  <arg name="viz_epistemic_std_max" default="" doc="px"/>
  <arg name="diagnostic_period" default="" doc="s between /diagnostics updates"/>
  <arg name="error_throttle" default="" doc="s between logs of one input problem"/>
  <arg name="online_adaptation" default="" doc="adapt the weights online, guarded"/>
  <arg name="adaptation_period" default="" doc="processed frames per adaptation step"/>
  <arg name="adapted_model_path" default="" doc="where ~save_adapted_model writes, resumed from when present"/>
  <arg name="max_stamp_skew" default="" doc="s: approximate_sync drops left/right sets further apart (0 = no limit)"/>
  <arg name="image_transport" default="raw"/>
  <arg name="rviz" default="false"/>
  <arg name="omp_wait_policy" default="passive" doc="the manager's OpenMP threads waiting for work sleep (passive) or spin (active): see bayes_stereo.launch"/>
  <arg name="ns" value="$(eval ('/' if camera.startswith('/') else '') + camera.strip('/'))"/>
  <!-- Relative, so every loader below must sit in the camera namespace (where the manager is):
       a nodelet loader resolves the manager's name in its own namespace. image_proc.launch puts
       its loaders in left/ and right/ and wants an absolute manager, which a relative camera
       cannot give: its three nodelets per side are declared here instead, remapped into left/
       and right/ (the same topics). -->
  <arg name="manager" value="bayes_stereo_manager"/>

  <group ns="$(arg ns)">
    <node pkg="nodelet" type="nodelet" name="bayes_stereo_manager" args="manager" output="screen"
          required="true">
      <!-- read by libgomp when the process starts -->
      <env name="OMP_WAIT_POLICY" value="$(arg omp_wait_policy)"/>
    </node>
    <!-- image_proc per side, as image_proc.launch: image_raw -> image_mono, image_color
         (debayer) -> image_rect, image_rect_color (rectify) -->
    <node pkg="nodelet" type="nodelet" name="left_debayer"
          args="load image_proc/debayer $(arg manager) --no-bond">
      <remap from="image_raw" to="left/image_raw"/>
      <remap from="image_mono" to="left/image_mono"/>
      <remap from="image_color" to="left/image_color"/>
    </node>
    <node pkg="nodelet" type="nodelet" name="left_rectify_mono"
          args="load image_proc/rectify $(arg manager) --no-bond">
      <remap from="image_mono" to="left/image_mono"/>
      <remap from="image_rect" to="left/image_rect"/>
    </node>
    <node pkg="nodelet" type="nodelet" name="left_rectify_color"
          args="load image_proc/rectify $(arg manager) --no-bond">
      <remap from="image_mono" to="left/image_color"/>
      <remap from="image_rect" to="left/image_rect_color"/>
    </node>
    <node pkg="nodelet" type="nodelet" name="right_debayer"
          args="load image_proc/debayer $(arg manager) --no-bond">
      <remap from="image_raw" to="right/image_raw"/>
      <remap from="image_mono" to="right/image_mono"/>
      <remap from="image_color" to="right/image_color"/>
    </node>
    <node pkg="nodelet" type="nodelet" name="right_rectify_mono"
          args="load image_proc/rectify $(arg manager) --no-bond">
      <remap from="image_mono" to="right/image_mono"/>
      <remap from="image_rect" to="right/image_rect"/>
    </node>
    <node pkg="nodelet" type="nodelet" name="right_rectify_color"
          args="load image_proc/rectify $(arg manager) --no-bond">
      <remap from="image_mono" to="right/image_color"/>
      <remap from="image_rect" to="right/image_rect_color"/>
    </node>
  </group>

  <include file="$(find bayes_stereo)/launch/bayes_stereo.launch">
    <arg name="camera" value="$(arg ns)"/>
    <!-- This file owns the manager (image_proc's nodelets and ours): opt in to the allocator and
         OpenBLAS settings for it (DEVELOPERS.md). -->
    <arg name="process_wide_cpu_settings" value="true"/>
    <arg name="manager" value="$(arg manager)"/>
    <arg name="params_file" value="$(arg params_file)"/>
    <arg name="model" value="$(arg model)"/>
    <arg name="num_samples" value="$(arg num_samples)"/>
    <arg name="num_workers" value="$(arg num_workers)"/>
    <arg name="threads_per_worker" value="$(arg threads_per_worker)"/>
    <arg name="frames_in_flight" value="$(arg frames_in_flight)"/>
    <arg name="seed" value="$(arg seed)"/>
    <arg name="approximate_sync" value="$(arg approximate_sync)"/>
    <arg name="image_topic" value="$(arg image_topic)"/>
    <arg name="bf16_3d" value="$(arg bf16_3d)"/>
    <arg name="queue_size" value="$(arg queue_size)"/>
    <arg name="publish_queue_size" value="$(arg publish_queue_size)"/>
    <arg name="max_pending" value="$(arg max_pending)"/>
    <arg name="hints" value="$(arg hints)"/>
    <arg name="mc_sampling" value="$(arg mc_sampling)"/>
    <arg name="uncertainty_mode" value="$(arg uncertainty_mode)"/>
    <arg name="input_scale" value="$(arg input_scale)"/>
    <arg name="max_input_pixels" value="$(arg max_input_pixels)"/>
    <arg name="upsampling" value="$(arg upsampling)"/>
    <arg name="softargmin_window" value="$(arg softargmin_window)"/>
    <arg name="sgbm_fusion" value="$(arg sgbm_fusion)"/>
    <arg name="fusion_measurement_variance" value="$(arg fusion_measurement_variance)"/>
    <arg name="max_sigma" value="$(arg max_sigma)"/>
    <arg name="viz_auto_range" value="$(arg viz_auto_range)"/>
    <arg name="viz_disparity_min" value="$(arg viz_disparity_min)"/>
    <arg name="viz_disparity_max" value="$(arg viz_disparity_max)"/>
    <arg name="viz_aleatoric_std_max" value="$(arg viz_aleatoric_std_max)"/>
    <arg name="viz_epistemic_std_max" value="$(arg viz_epistemic_std_max)"/>
    <arg name="diagnostic_period" value="$(arg diagnostic_period)"/>
    <arg name="error_throttle" value="$(arg error_throttle)"/>
    <arg name="online_adaptation" value="$(arg online_adaptation)"/>
    <arg name="adaptation_period" value="$(arg adaptation_period)"/>
    <arg name="adapted_model_path" value="$(arg adapted_model_path)"/>
    <arg name="max_stamp_skew" value="$(arg max_stamp_skew)"/>
    <arg name="image_transport" value="$(arg image_transport)"/>
    <arg name="rviz" value="$(arg rviz)"/>
  </include>
</launch>
