#!/usr/bin/env python3
"""Launch files pass every node parameter through (test/ros/launch_args.test).

bayes_stereo.launch and bayes_stereo_raw.launch are resolved with roslaunch's own XML loader (the
code `roslaunch` runs; nothing is started) with every key of config/default.yaml given a
non-default value as an argument: each must land in the node's private namespace with that value.
Also: params_file loads over the defaults and arguments win over it; a relative camera namespace
works (it is taken from the root); the raw file's nodelets name an existing manager.
"""
import os
import sys
import tempfile
import unittest

import roslaunch.config
import roslaunch.xmlloader
import rospkg
import yaml

PKG = rospkg.RosPack().get_path("bayes_stereo")
LAUNCH = {
    "rectified": os.path.join(PKG, "launch", "bayes_stereo.launch"),
    "raw": os.path.join(PKG, "launch", "bayes_stereo_raw.launch"),
}
with open(os.path.join(PKG, "config", "default.yaml")) as f:
    DEFAULTS = yaml.safe_load(f)


def non_default(key, value):
    """A valid value different from the default, of the same type."""
    if key == "model":
        return "random:probabilistic:tiny"
    if key == "hints":
        return "none"
    if key == "mc_sampling":
        return "antithetic"
    if key == "uncertainty_mode":
        return "propagation"
    if key == "upsampling":
        return "bilinear"
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return {"max_input_pixels": 123456}.get(key, value + 3)
    if isinstance(value, float):
        return {"input_scale": 0.5}.get(key, value + 1.25)
    raise AssertionError("unexpected type of %s: %r" % (key, value))


def load(launch, args):
    config = roslaunch.config.ROSLaunchConfig()
    argv = ["%s:=%s" % (k, str(v).lower() if isinstance(v, bool) else v) for k, v in args.items()]
    roslaunch.xmlloader.XmlLoader().load(launch, config, argv=argv, verbose=False)
    return config


def node_params(config, ns):
    prefix = ns.rstrip("/") + "/bayes_stereo/"
    return {k[len(prefix):]: p.value for k, p in config.params.items() if k.startswith(prefix)}


class LaunchArgs(unittest.TestCase):
    def test_defaults_come_from_default_yaml(self):
        for name, launch in LAUNCH.items():
            with self.subTest(launch=name):
                got = node_params(load(launch, {}), "/stereo")
                for key, value in DEFAULTS.items():
                    self.assertEqual(got.get(key), value, "%s: %s" % (name, key))

    def test_every_parameter_is_an_argument(self):
        wanted = {k: non_default(k, v) for k, v in DEFAULTS.items()}
        self.assertEqual(len(wanted), 27, "a key of config/default.yaml is not covered")
        for name, launch in LAUNCH.items():
            with self.subTest(launch=name):
                got = node_params(load(launch, wanted), "/stereo")
                for key, value in wanted.items():
                    self.assertIn(key, got, "%s does not pass %s" % (name, key))
                    self.assertEqual(got[key], value, "%s: %s" % (name, key))
                    self.assertEqual(type(got[key]), type(value), "%s: %s" % (name, key))

    def test_max_pending_4(self):
        for name, launch in LAUNCH.items():
            with self.subTest(launch=name):
                got = node_params(load(launch, {"max_pending": 4}), "/stereo")
                self.assertEqual(got["max_pending"], 4)
                self.assertEqual(got["num_samples"], DEFAULTS["num_samples"])

    def test_params_file_then_arguments(self):
        with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
            yaml.safe_dump({"max_pending": 7, "max_sigma": 1.5}, f)
        try:
            for name, launch in LAUNCH.items():
                with self.subTest(launch=name):
                    got = node_params(load(launch, {"params_file": f.name, "max_sigma": 3.0}),
                                      "/stereo")
                    self.assertEqual(got["max_pending"], 7, "params_file over default.yaml")
                    self.assertEqual(got["max_sigma"], 3.0, "an argument over params_file")
                    self.assertEqual(got["num_workers"], DEFAULTS["num_workers"])
        finally:
            os.unlink(f.name)

    def test_video_rate_preset(self):
        path = os.path.join(PKG, "config", "video_rate.yaml")
        with open(path) as f:
            preset = yaml.safe_load(f)
        self.assertTrue(preset, "config/video_rate.yaml is empty")
        for key, value in preset.items():
            self.assertIn(key, DEFAULTS, "video_rate.yaml: unknown parameter %s" % key)
            self.assertEqual(type(value), type(DEFAULTS[key]), "video_rate.yaml: %s" % key)
            self.assertNotEqual(value, DEFAULTS[key], "video_rate.yaml repeats the default of %s" % key)
        for name, launch in LAUNCH.items():
            with self.subTest(launch=name):
                got = node_params(load(launch, {"params_file": path}), "/stereo")
                for key, value in preset.items():
                    self.assertEqual(got[key], value, "%s: %s" % (name, key))
                self.assertEqual(got["num_samples"], DEFAULTS["num_samples"])

    def test_omp_wait_policy_on_the_process_that_computes(self):
        # The standalone node (rectified) and the manager (raw) get OMP_WAIT_POLICY, passive unless
        # the argument says otherwise; the nodelet loader of the raw file is not the process.
        worker = {"rectified": "/stereo/bayes_stereo", "raw": "/stereo/bayes_stereo_manager"}
        for name, launch in LAUNCH.items():
            for policy in (None, "active"):
                with self.subTest(launch=name, policy=policy):
                    args = {} if policy is None else {"omp_wait_policy": policy}
                    nodes = {n.namespace + n.name: n for n in load(launch, args).nodes}
                    env = dict(nodes[worker[name]].env_args)
                    self.assertEqual(env.get("OMP_WAIT_POLICY"), policy or "passive")

    def test_relative_camera_namespace(self):
        for camera in ("stereo", "/stereo", "/stereo/", "rig/stereo"):
            ns = "/" + camera.strip("/")
            for name, launch in LAUNCH.items():
                with self.subTest(launch=name, camera=camera):
                    config = load(launch, {"camera": camera, "max_pending": 4})
                    self.assertEqual(node_params(config, ns).get("max_pending"), 4)
                    nodes = {n.namespace + n.name: n for n in config.nodes}
                    self.assertIn(ns + "/bayes_stereo", nodes)
                    if name == "raw":
                        # Every nodelet loads into the manager that this file starts.
                        manager = ns + "/bayes_stereo_manager"
                        self.assertIn(manager, nodes)
                        for n in config.nodes:
                            if n.type == "nodelet" and n.args.startswith("load"):
                                self.assertEqual(n.args.split()[2], manager, n.name)


if __name__ == "__main__":
    import rostest

    rostest.rosrun("bayes_stereo", "launch_args", LaunchArgs, sys.argv)
