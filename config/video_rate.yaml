# Video-rate uncertainty on a 2-core CPU, loaded over config/default.yaml with
#   roslaunch bayes_stereo bayes_stereo.launch params_file:=$(rospack find bayes_stereo)/config/video_rate.yaml
# Both variances from one sampling-free pass per frame (docs/propagation.md) and two frames
# estimated side by side, one thread each: more frames per second than the defaults' one frame of
# 2 workers, at a higher latency per frame and an epistemic map that is an approximation of the
# Monte-Carlo one (docs/benchmarks.md has the frame times, docs/propagation.md its agreement).
uncertainty_mode: propagation
frames_in_flight: 2
num_workers: 1
# The network at up to 320x240-class sizes (752x480 -> 347x221): the default budget's larger
# input (config/default.yaml) is sized for 5 Hz in MC mode, not for video rate.
max_input_pixels: 76800
