#!/usr/bin/env python3
"""Runs a test script and writes its verdict as a JUnit result (one test case).

junit_run.py RESULT_XML NAME COMMAND [ARGS...]

The command passes when it exits 0 and its output has no gtest/unittest failure line (a rostest
run with --text can exit 0 while the gtest inside it failed). The output is kept beside the
result (RESULT_XML with .log) and its last 60 lines go into the failure message.
Exits with the command's status (1 when a failure line overrides a 0).
"""
import os
import re
import subprocess
import sys
import time
from xml.sax.saxutils import escape, quoteattr

FAILURE_LINE = re.compile(r"^\[  FAILED  \]|^FAILURE|^FAILED \(|^FAIL: |^ERROR: ", re.M)


def main(argv):
    if len(argv) < 4:
        sys.stderr.write("usage: junit_run.py RESULT_XML NAME COMMAND [ARGS...]\n")
        return 2
    result, name, command = argv[1], argv[2], argv[3:]
    os.makedirs(os.path.dirname(os.path.abspath(result)), exist_ok=True)
    log_path = os.path.splitext(result)[0] + ".log"
    t0 = time.time()
    with open(log_path, "wb") as log:
        rc = subprocess.call(command, stdout=log, stderr=subprocess.STDOUT)
    seconds = time.time() - t0
    with open(log_path, "rb") as log:
        output = log.read().decode("utf-8", "replace")
    if rc == 0 and FAILURE_LINE.search(output):
        rc = 1
    failure = ""
    if rc != 0:
        tail = "\n".join(output.splitlines()[-60:])
        failure = '<failure message=%s type="failure">%s</failure>' % (
            quoteattr("%s exited %d (log: %s)" % (name, rc, log_path)), escape(tail))
    with open(result, "w") as f:
        f.write('<?xml version="1.0" encoding="utf-8"?>\n')
        f.write('<testsuite name=%s tests="1" failures="%d" errors="0" time="%.1f">\n'
                % (quoteattr(name), 1 if rc else 0, seconds))
        f.write('  <testcase classname="bayes_stereo" name=%s time="%.1f">%s</testcase>\n'
                % (quoteattr(name), seconds, failure))
        f.write("</testsuite>\n")
    sys.stdout.write(output[-20000:] if rc else "")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv))
