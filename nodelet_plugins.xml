<library path="lib/libbayes_stereo_ros">
  <class name="bayes_stereo/disparity" type="bayes_stereo::DisparityNodelet"
         base_class_type="nodelet::Nodelet">
    <description>
      Probabilistic GC-Net stereo: synchronised rectified left/right images and camera_infos in;
      mean disparity (stereo_msgs/DisparityImage), aleatoric and epistemic variance (32FC1, px^2),
      a bundled DisparityUncertainty, a confident disparity, an organised point cloud with
      sigma_d / sigma_z, and colour-mapped views out.
    </description>
  </class>
</library>
