#!/usr/bin/env python3
"""The shipped launch files start without a warning (test/ros/startup_log.test).

Each launch file is started as a user starts it (roslaunch, the default model, no other
argument than a camera namespace of its own) on the test's master until the node has finished
starting (it advertises its outputs last, after the warm-up frames), then stopped; no line of its
output may be a WARN or an ERROR. (The node's stdout is a pipe here, so its INFO lines arrive
when it exits; WARN and ERROR go to stderr at once.)
"""
import os
import re
import select
import signal
import subprocess
import time
import unittest

import rosgraph
import rospkg

PKG = rospkg.RosPack().get_path("bayes_stereo")
TIMEOUT_S = 180.0  # the default model loads and runs its warm-up frames on a shared CPU
SETTLE_S = 2.0  # after the outputs appear: the last start-up lines
BAD = re.compile(r"^\s*\[ ?(WARN|ERROR|FATAL)\]|^(WARNING|ERROR)\b")
ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]|\x1b\][^\x07]*\x07")  # colours, terminal titles


def advertised(topic):
    try:
        return any(t == topic for t, _ in rosgraph.Master("/startup_log").getPublishedTopics(""))
    except Exception:  # the master is busy: ask again
        return False


def start_and_read(launch, camera):
    """(whether the node finished starting, every output line); the launch is stopped."""
    cmd = ["roslaunch", "--screen", os.path.join(PKG, "launch", launch), "camera:=" + camera]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         start_new_session=True)
    output, started, t0, ready_at = b"", False, time.time(), None
    try:
        while time.time() - t0 < TIMEOUT_S and p.poll() is None:
            if select.select([p.stdout], [], [], 0.5)[0]:
                output += os.read(p.stdout.fileno(), 65536)
            if ready_at is None and advertised("/%s/disparity" % camera):
                ready_at = time.time()
            if ready_at is not None and time.time() - ready_at > SETTLE_S:
                started = True
                break
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
        try:
            rest, _ = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            rest, _ = p.communicate()
        output += rest or b""
    return started, ANSI.sub("", output.decode("utf-8", "replace")).splitlines()


class StartupLog(unittest.TestCase):
    def check(self, launch, camera):
        started, lines = start_and_read(launch, camera)
        tail = "\n".join(lines[-40:])
        self.assertTrue(started, "%s did not advertise /%s/disparity within %.0f s; its output "
                        "ends:\n%s" % (launch, camera, TIMEOUT_S, tail))
        self.assertTrue(any("warm-up timing" in l for l in lines),
                        "%s: the node's start-up lines are missing:\n%s" % (launch, tail))
        bad = [l for l in lines if BAD.search(l)]
        self.assertEqual(bad, [], "%s logged at start-up:\n%s" % (launch, "\n".join(bad)))

    def test_rectified_launch(self):
        self.check("bayes_stereo.launch", "startup_rect")

    def test_raw_launch(self):
        self.check("bayes_stereo_raw.launch", "startup_raw")


if __name__ == "__main__":
    import rostest
    rostest.rosrun("bayes_stereo", "startup_log", StartupLog)
