#!/usr/bin/env python3
"""package.xml declares what the launch files run (test/ros/package_deps.test).

Every ROS package a launch file in launch/ names -- a node's pkg="...", a $(find ...), a nodelet
loaded as pkg/Type -- must be an exec_depend (or depend) of package.xml, or a binary install of
bayes_stereo would launch into a missing package. Conversely an exec-only dependency must be
used by a launch file, so a stale one does not pull an unused package in.
"""
import glob
import os
import re
import sys
import unittest
import xml.etree.ElementTree as ET

import rospkg

PKG = rospkg.RosPack().get_path("bayes_stereo")
# Exec-only dependencies used by the code, not by a launch file.
EXEC_ONLY_FOR_CODE = {"message_runtime"}


def declared():
    """(exec dependencies, exec-only dependencies) of package.xml."""
    root = ET.parse(os.path.join(PKG, "package.xml")).getroot()
    names = lambda tag: {e.text.strip() for e in root.findall(tag)}
    exec_only = names("exec_depend") | names("run_depend")
    return names("depend") | exec_only, exec_only


def launched():
    """{package: [launch files naming it]} over launch/*.launch, bayes_stereo itself left out."""
    out = {}
    for path in sorted(glob.glob(os.path.join(PKG, "launch", "*.launch"))):
        for element in ET.parse(path).iter():
            found = set(re.findall(r"\$\(find\s+([A-Za-z0-9_]+)\)", " ".join(element.attrib.values())))
            if element.tag in ("node", "test") and "pkg" in element.attrib:
                found.add(element.attrib["pkg"])
                args = element.attrib.get("args", "").split()
                if element.attrib["pkg"] == "nodelet" and len(args) >= 2 and args[0] in (
                        "load", "standalone"):
                    found.add(args[1].split("/")[0])
            for name in found - {"bayes_stereo"}:
                out.setdefault(name, []).append(os.path.basename(path))
    return out


class PackageDeps(unittest.TestCase):
    def test_launch_files_find_their_packages(self):
        used = launched()
        self.assertIn("image_proc", used, "the parser misses bayes_stereo_raw.launch's nodelets")
        exec_deps, _ = declared()
        missing = {p: f for p, f in used.items() if p not in exec_deps}
        self.assertEqual(missing, {}, "named by launch files but no exec_depend in package.xml")

    def test_exec_only_dependencies_are_launched(self):
        _, exec_only = declared()
        unused = exec_only - set(launched()) - EXEC_ONLY_FOR_CODE
        self.assertEqual(unused, set(), "exec_depend in package.xml that no launch file uses")


if __name__ == "__main__":
    import rostest

    rostest.rosrun("bayes_stereo", "package_deps", PackageDeps, sys.argv)
