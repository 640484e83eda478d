#!/usr/bin/env python3
"""The house rules, checked on the source tree and the built binaries.

check_structure.py [DEVEL_LIB_DIR]   (DEVEL_LIB_DIR: build/.ws/devel/lib; skips the link checks
                                      when absent)
1. No function in src/ is longer than MAX_LINES lines (universal-ctags' end lines; a lambda
   counts as part of the function around it).
2. A function declared in include/bayes_stereo/**/NAME.hpp and defined in a .cpp is defined in a
   NAME.cpp (templates and inline definitions stay in the header).
3. What the robot runs links the runtime library only: the nodelet library, the node and the
   runtime library itself do not load libbayes_stereo_lab.so (ldd).
4. Neither core library includes a ROS header (the build refuses it too).
5. No line of what a user reads (README.md, docs/ outside docs/history/, src, include, test,
   config, launch, msg, cfg, scripts, models/README.md and each model's command.txt) names a
   working session or an issue by its number: those pages say what is; dated records live in docs/history/.
6. No .cpp in src/ is longer than MAX_FILE_LINES lines: a file that grows past it holds more than
   one concern and is split by concern.
7. The ROS folders hold ROS code only: every .cpp and .hpp in src/ros/, src/ros_tools/ and
   src/nodes/, and every ROS-layer header (include/bayes_stereo/*.hpp, not its runtime/ and lab/
   folders) includes a ROS header (ROS_HEADERS: roscpp, nodelet, rosbag, the message packages,
   image_transport, cv_bridge, ...) or, a header, forward-declares the ROS types of its API
   (`namespace ros {`, `namespace XmlRpc {`). ROS-free code belongs in runtime/, lab/ or tools/.
Prints every violation and "structure: N checks, M violations"; exits 1 on any violation.
"""
import collections
import glob
import json
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAX_LINES = 80
MAX_FILE_LINES = 600
# The packages whose headers make a file ROS code: those the ROS layer includes (and the messages
# and dynamic_reconfigure config this package generates, <bayes_stereo/NAME.h>).
ROS_HEADERS = ("ros", "nodelet", "pluginlib", "rosbag", "roslib", "xmlrpcpp", "sensor_msgs",
               "stereo_msgs", "std_msgs", "std_srvs", "diagnostic_msgs", "rosgraph_msgs",
               "image_transport", "cv_bridge", "image_geometry", "message_filters",
               "dynamic_reconfigure", "diagnostic_updater")
ros_include = re.compile(r'#\s*include\s*[<"]((' + "|".join(ROS_HEADERS) +
                         r')/|bayes_stereo/\w+\.h[>"])')
violations = []
checks = 0


def ctags(paths, kinds):
    out = subprocess.run(
        ["ctags", "--output-format=json", "--fields=+neZK", "--c++-kinds=" + kinds,
         "--language-force=C++", "-o", "-"] + paths,
        check=True, capture_output=True, text=True).stdout
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def sources(top, ext):
    found = []
    for d, _, files in os.walk(os.path.join(ROOT, top)):
        found += [os.path.join(d, f) for f in files if f.endswith(ext)]
    return sorted(found)


def rel(p):
    return os.path.relpath(p, ROOT)


cpps = sources("src", ".cpp")
defs = [t for t in ctags(cpps, "f") if not t["name"].startswith("__anon")]
# 1. function length
for t in defs:
    checks += 1
    n = t.get("end", t["line"]) - t["line"] + 1
    if n > MAX_LINES:
        where = t.get("scope", "")
        violations.append(f"{rel(t['path'])}:{t['line']}: {where + '::' if where else ''}"
                          f"{t['name']} is {n} lines (max {MAX_LINES})")

# 2. header/implementation names
defined_in = collections.defaultdict(set)  # qualified name -> stems of the .cpp files
for t in defs:
    scope = t.get("scope", "")
    defined_in[(scope + "::" if scope else "") + t["name"]].add(
        os.path.splitext(os.path.basename(t["path"]))[0])
headers = sources("include/bayes_stereo", ".hpp") + sources("src", ".hpp")
for t in ctags(headers, "p"):
    scope = t.get("scope", "")
    name = (scope + "::" if scope else "") + t["name"]
    stem = os.path.splitext(os.path.basename(t["path"]))[0]
    stems = defined_in.get(name)
    if not stems:
        continue  # inline, template, defaulted or pure virtual: nothing in a .cpp
    checks += 1
    if stem not in stems:
        violations.append(f"{rel(t['path'])}:{t['line']}: {name} is implemented in "
                          f"{', '.join(sorted(s + '.cpp' for s in stems))}, not {stem}.cpp")

# 3. link graph of what the robot runs
lib_dir = sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "build/.ws/devel/lib")
robot = [os.path.join(lib_dir, "libbayes_stereo_ros.so"),
         os.path.join(lib_dir, "libbayes_stereo_runtime.so"),
         os.path.join(lib_dir, "bayes_stereo", "bayes_stereo_node")]
if all(os.path.exists(p) for p in robot):
    for p in robot:
        checks += 1
        ldd = subprocess.run(["ldd", p], capture_output=True, text=True).stdout
        if "libbayes_stereo_lab" in ldd:
            violations.append(f"{p} loads libbayes_stereo_lab.so: the node must run on the "
                              "runtime library only")
        if "bayes_stereo_node" not in p and "libbayes_stereo_runtime" not in p and \
                "libbayes_stereo_runtime" not in ldd:
            violations.append(f"{p} does not load libbayes_stereo_runtime.so")
    # The runtime exports no lab symbol: none of the lab's classes is defined in it.
    checks += 1
    nm = subprocess.run(["nm", "-DC", "--defined-only", robot[1]], capture_output=True,
                        text=True).stdout
    for lab_symbol in ("SyntheticGenerator", "TrainingSession", "CliArgs", "runTraining",
                       "readPfm", "drawColorBar"):
        if lab_symbol in nm:
            violations.append(f"{robot[1]} defines lab symbol {lab_symbol}")
else:
    print(f"structure: no build in {lib_dir}: link checks skipped")

# 4. no ROS in either core library
for top in ("src/runtime", "src/lab", "include/bayes_stereo/runtime", "include/bayes_stereo/lab"):
    for p in sources(top, ".cpp") + sources(top, ".hpp"):
        checks += 1
        for i, line in enumerate(open(p), 1):
            if ros_include.search(line):
                violations.append(f"{rel(p)}:{i}: ROS include in the ROS-free core")

# 5. no session or issue numbers outside docs/history/ (the pattern is built from pieces so that
# this file does not match it)
numbered = re.compile("(" + "sess" + "ion|" + "iss" + "ue)[ -]?#?[0-9]", re.IGNORECASE)
user_files = [os.path.join(ROOT, "README.md"), os.path.join(ROOT, "models", "README.md")]
user_files += sorted(glob.glob(os.path.join(ROOT, "models", "*", "command.txt")))
for top in ("docs", "src", "include", "test", "config", "launch", "msg", "cfg", "scripts"):
    user_files += [p for p in sources(top, "")
                   if not rel(p).startswith(os.path.join("docs", "history") + os.sep)]
for p in user_files:
    if not os.path.isfile(p):
        continue
    with open(p, "rb") as f:
        data = f.read()
    if b"\0" in data:
        continue  # binary (a PNG, a model): no lines to read
    checks += 1
    for i, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
        if numbered.search(line):
            violations.append(f"{rel(p)}:{i}: names a session or issue number")

# 6. file length
for p in cpps:
    checks += 1
    with open(p, encoding="utf-8", errors="replace") as f:
        n = sum(1 for _ in f)
    if n > MAX_FILE_LINES:
        violations.append(f"{rel(p)} is {n} lines (max {MAX_FILE_LINES}): split it by concern")

# 7. only ROS code in the ROS folders
ros_forward = re.compile(r"^\s*namespace\s+(ros|XmlRpc)\s*\{")
ros_layer = [p for p in sources("include/bayes_stereo", ".hpp")
             if os.path.dirname(p) == os.path.join(ROOT, "include", "bayes_stereo")]
for top in ("src/ros", "src/ros_tools", "src/nodes"):
    ros_layer += sources(top, ".cpp") + sources(top, ".hpp")
for p in ros_layer:
    checks += 1
    with open(p, encoding="utf-8", errors="replace") as f:
        lines = f.readlines()
    if any(ros_include.search(line) for line in lines):
        continue
    if p.endswith(".hpp") and any(ros_forward.search(line) for line in lines):
        continue
    violations.append(f"{rel(p)} includes no ROS header: ROS-free code belongs in "
                      "src/runtime, src/lab or src/tools")

for v in violations:
    print("VIOLATION " + v)
print(f"structure: {checks} checks, {len(violations)} violations")
sys.exit(1 if violations else 0)
