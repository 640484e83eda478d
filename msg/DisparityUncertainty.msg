# Disparity with its uncertainty under one header (the left image's), for consumers that need
# the mean and both variances of the same frame together. Published on `disparity_uncertainty`.
Header header

# Mean disparity over the T Monte-Carlo samples, px, with f, T, search range and valid window
# (same content as the `disparity` topic).
stereo_msgs/DisparityImage disparity

# 32FC1, px^2, same size as disparity.image: mean predicted (aleatoric) variance and variance of
# the T predictions (epistemic). Their sum is the total predictive variance.
# The aleatoric head models the residual of each prediction as a Laplace distribution and outputs
# its log scale s (b = e^s px, trained with the Laplace NLL 0.5 e^{-s}|r| + 0.5 s, minimised at
# b = E|r|); its variance is the Laplace variance 2 b^2 = 2 e^{2s} px^2. Both variances include the
# model's post-hoc calibration factor sigma_scale^2 (checkpoint metadata, fitted by `calibrate` on
# synthetic validation data; 1 when absent). For intervals, read the total as a Laplace with
# variance sigma^2 (b = sigma / sqrt 2): +-1 sigma nominally holds 75.7%, +-2 sigma 94.1%.
sensor_msgs/Image aleatoric_variance
sensor_msgs/Image epistemic_variance

# Sampling: T requested and predictions actually run (1 for a deterministic model).
uint32 num_samples_requested
uint32 num_samples

# The model: its name (checkpoint stem or random:<variant>:<preset>) and whether its weights are
# untrained (random initialisation).
string model_name
bool random_weights

# Factor the pair was scaled by before the network (1 = full resolution); outputs are always at the
# input resolution.
float32 input_scale

# Timings, ms: core estimate() wall time, its per-sample share, time the frame waited in the queue,
# arrival at the node (synchroniser callback) to publish (steady wall clock), and header stamp to
# publish (ros::Time, so sim time when use_sim_time is set).
float64 inference_ms
float64 ms_per_sample
float64 queue_ms
float64 node_latency_ms
float64 latency_ms
