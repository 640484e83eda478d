#!/usr/bin/env python3
"""Launch files pass every node parameter through (test/ros/launch_args.test).

bayes_stereo.launch and bayes_stereo_raw.launch are resolved with roslaunch's own XML loader (the
code `roslaunch` runs; nothing is started) with every key of config/default.yaml given a
non-default value as an argument: each must land in the node's private namespace with that value.
Also: params_file loads over the defaults and arguments win over it; a relative camera namespace
is resolved in the enclosing namespace (the root when launched alone, /robot1 when included under
<group ns="robot1">) and an absolute one is kept; the raw file's nodelets name the manager it
starts.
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
    if key == "image_topic":
        return "image_rect"
    if key == "adapted_model_path":
        return "/tmp/adapted.pt"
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


def load_included(launch, group, args):
    """`launch` included under <group ns="GROUP">, with `args` given to the include."""
    arg_lines = "".join('<arg name="%s" value="%s"/>' % kv for kv in args.items())
    with tempfile.NamedTemporaryFile("w", suffix=".launch", delete=False) as f:
        f.write('<launch><group ns="%s"><include file="%s">%s</include></group></launch>'
                % (group, launch, arg_lines))
    try:
        return load(f.name, {})
    finally:
        os.unlink(f.name)


def resolve(name, namespace):
    """A ROS name as a node in `namespace` resolves it (no private names here)."""
    return name if name.startswith("/") else namespace.rstrip("/") + "/" + name


def resolved_remaps(node):
    """{resolved from: resolved to} of a node's remappings, as the node applies them."""
    return {resolve(a, node.namespace): resolve(b, node.namespace) for a, b in node.remap_args}


def nodelet_managers(config):
    """{loader name: resolved manager} of every nodelet loader."""
    out = {}
    for n in config.nodes:
        if n.package == "nodelet" and n.args.startswith("load"):
            out[n.namespace + n.name] = resolve(n.args.split()[2], n.namespace)
    return out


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
        self.assertEqual(len(wanted), 33, "a key of config/default.yaml is not covered")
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

    def test_camera_namespace_when_launched_alone(self):
        # Alone, a relative camera resolves in the root namespace: the same as the absolute one.
        for camera in (None, "stereo", "/stereo", "/stereo/", "stereo/", "rig/stereo"):
            ns = "/" + (camera or "stereo").strip("/")
            for name, launch in LAUNCH.items():
                with self.subTest(launch=name, camera=camera):
                    args = {"max_pending": 4}
                    if camera is not None:
                        args["camera"] = camera
                    config = load(launch, args)
                    self.assertEqual(node_params(config, ns).get("max_pending"), 4)
                    nodes = {n.namespace + n.name: n for n in config.nodes}
                    self.assertIn(ns + "/bayes_stereo", nodes)
                    if name == "raw":
                        # Every nodelet loads into the manager that this file starts.
                        manager = ns + "/bayes_stereo_manager"
                        self.assertIn(manager, nodes)
                        loaders = nodelet_managers(config)
                        self.assertEqual(len(loaders), 7, "6 image_proc nodelets and ours")
                        for loader, target in loaders.items():
                            self.assertEqual(target, manager, loader)

    def test_relative_camera_namespace_resolves_in_the_enclosing_group(self):
        # <group ns="robot1"><include .../></group>: everything lands in /robot1/stereo.
        for camera, ns in ((None, "/robot1/stereo"), ("stereo", "/robot1/stereo"),
                           ("rig/stereo/", "/robot1/rig/stereo"), ("/stereo", "/stereo")):
            for name, launch in LAUNCH.items():
                with self.subTest(launch=name, camera=camera):
                    args = {"max_pending": 4, "rviz": "true"}
                    if camera is not None:
                        args["camera"] = camera
                    config = load_included(launch, "robot1", args)
                    got = node_params(config, ns)
                    self.assertEqual(got.get("max_pending"), 4, sorted(config.params))
                    self.assertEqual(got.get("model"), DEFAULTS["model"])
                    if ns != "/stereo":
                        outside = [k for k in config.params if k.startswith("/stereo/")]
                        self.assertEqual(outside, [], "parameters outside the group")
                    nodes = {n.namespace + n.name: n for n in config.nodes}
                    node = nodes.get(ns + "/bayes_stereo")
                    self.assertIsNotNone(node, sorted(nodes))
                    # The node subscribes left/image_rect, ... relative to its namespace.
                    self.assertEqual(resolve("left/image_rect", node.namespace),
                                     ns + "/left/image_rect")
                    rviz = resolved_remaps(nodes["/robot1/bayes_stereo_rviz"])
                    self.assertEqual(rviz["/stereo/viz/overview"], ns + "/viz/overview")
                    self.assertEqual(rviz["/stereo/points2"], ns + "/points2")
                    if name == "raw":
                        manager = ns + "/bayes_stereo_manager"
                        self.assertIn(manager, nodes)
                        for loader, target in nodelet_managers(config).items():
                            self.assertEqual(target, manager, loader)
                        # image_proc rectifies the camera's own topics into the ones ours reads.
                        for side in ("left", "right"):
                            debayer = resolved_remaps(nodes["%s/%s_debayer" % (ns, side)])
                            self.assertEqual(debayer[ns + "/image_raw"],
                                             "%s/%s/image_raw" % (ns, side))
                            rect = resolved_remaps(nodes["%s/%s_rectify_mono" % (ns, side)])
                            self.assertEqual(rect[ns + "/image_mono"], debayer[ns + "/image_mono"])
                            self.assertEqual(rect[ns + "/image_rect"],
                                             "%s/%s/image_rect" % (ns, side))
                            color = resolved_remaps(nodes["%s/%s_rectify_color" % (ns, side)])
                            self.assertEqual(color[ns + "/image_mono"],
                                             debayer[ns + "/image_color"])
                            self.assertEqual(color[ns + "/image_rect"],
                                             "%s/%s/image_rect_color" % (ns, side))

if __name__ == "__main__":
    import rostest

    rostest.rosrun("bayes_stereo", "launch_args", LaunchArgs, sys.argv)
