#!/usr/bin/env bash
# Installs every Debian package bayes_stereo needs, when missing. Idempotent; quiet on a ready machine.
set -euo pipefail
PKGS=(
  build-essential cmake git clang-format libgtest-dev googletest
  libtorch-dev libgloo-dev libopenblas0-pthread libopencv-dev opencv-doc libeigen3-dev nlohmann-json3-dev
  catkin python3-catkin-pkg python3-empy ros-core-dev ros-message-generation
  libroscpp-dev libcv-bridge-dev libimage-transport-dev libimage-geometry-dev libstereo-msgs-dev
  libmessage-filters-dev libnodelet-dev libnodeletlib-dev libnodeletlib-tools librosbag-dev
  librostest-dev python3-rostest python3-roslaunch rosout libdiagnostic-updater-dev
  libdynamic-reconfigure-config-init-mutex-dev python3-dynamic-reconfigure
  ros-sensor-msgs ros-stereo-msgs python3-sensor-msgs python3-stereo-msgs python3-rosbag rosbash
  libstereo-image-proc-dev ros-stereo-image-proc image-transport-tools libdepth-image-proc-dev
  libstd-srvs-dev ros-std-srvs python3-std-srvs python3-diagnostic-msgs
  rviz xvfb imagemagick x11-utils libgl1-mesa-dri libglx-mesa0 python3-yaml universal-ctags
)
missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${#missing[@]} missing packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
