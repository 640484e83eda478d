#!/usr/bin/env python3
"""Summarises the JUnit results of `catkin_make run_tests` (scripts/test.sh prints this).

test_summary.py RESULTS_DIR

One line per suite (PASS/FAIL, its cases, its time), the failing cases with the start of their
message, then "suites: ..." and "tests: N passed, M failed" (every JUnit case; the fuzz corpus
and the CLI contract count their own cases, from the log beside their result). Exits 1 on any
failure, or when no result is there.
"""
import glob
import os
import re
import sys
import xml.etree.ElementTree as ET

OWN_CASES = re.compile(r"^(?:fuzz corpus|cli contract): (\d+) passed, (\d+) failed$", re.M)


def suite_name(path):
    base = os.path.splitext(os.path.basename(path))[0]
    base = re.sub(r"^rostest-test_ros_", "rostest_", base)
    return re.sub(r"^(gtest|script)-", "", base)


def cases(root):
    """(case name, failure text or None) for every test case under `root`."""
    out = []
    for tc in root.iter("testcase"):
        bad = tc.find("failure")
        if bad is None:
            bad = tc.find("error")
        text = None
        if bad is not None:
            text = (bad.get("message") or "") + "\n" + (bad.text or "")
        out.append(("%s.%s" % (tc.get("classname", ""), tc.get("name", "")), text))
    return out


def main(argv):
    if len(argv) != 2:
        sys.stderr.write("usage: test_summary.py RESULTS_DIR\n")
        return 2
    files = sorted(glob.glob(os.path.join(argv[1], "*.xml")))
    # A rostest writes rostest-test_ros_NAME.xml (one case per test node: did it run and pass)
    # and its test node rosunit-NAME.xml (the node's own cases): one suite of both.
    inner = {os.path.basename(f)[len("rosunit-"):]: f for f in files
             if os.path.basename(f).startswith("rosunit-")}
    files = [f for f in files if not os.path.basename(f).startswith("rosunit-")]
    if not files:
        print("no test results in %s" % argv[1])
        return 1
    suites_ok = suites_bad = passed = failed = 0
    failing = []
    for path in files:
        name = suite_name(path)
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError as e:
            root, parse_error = None, str(e)
        found = cases(root) if root is not None else [(name, "unreadable result: " + parse_error)]
        node = inner.get(name[len("rostest_"):] + ".xml") if name.startswith("rostest_") else None
        if node:
            try:
                node_cases = cases(ET.parse(node).getroot())
            except ET.ParseError as e:
                node_cases = [(name, "unreadable result: %s" % e)]
            # The node's cases count; a failed launch or node shows in rostest's own case.
            found = node_cases + [(c, t) for c, t in found if t is not None]
        bad = [(c, t) for c, t in found if t is not None]
        seconds = float(root.get("time", 0) or 0) if root is not None else 0.0
        n_pass, n_fail = len(found) - len(bad), len(bad)
        log = os.path.splitext(path)[0] + ".log"
        if os.path.exists(log):
            own = OWN_CASES.findall(open(log, errors="replace").read())
            if own:  # the script's own cases; a failed script with none failed counts one
                n_pass, n_fail = int(own[-1][0]), int(own[-1][1])
                n_fail += 1 if bad and n_fail == 0 else 0
        passed += n_pass
        failed += n_fail
        if bad or not found:
            suites_bad += 1
            failing.append(name)
            print("FAIL %s (%d cases, %d failed, %.0f s) -- %s" % (name, len(found), len(bad), seconds, path))
            for c, t in bad[:10]:
                print("  %s: %s" % (c, "\n    ".join(t.strip().splitlines()[-30:])))
        else:
            suites_ok += 1
            print("PASS %s (%d cases, %.0f s)" % (name, n_pass, seconds))
    print()
    print("suites: %d passed, %d failed" % (suites_ok, suites_bad))
    print("tests: %d passed, %d failed" % (passed, failed))
    if failing:
        print("failed: " + " ".join(failing))
    return 1 if failing else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
