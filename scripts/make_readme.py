#!/usr/bin/env python3
"""Writes the generated blocks of README.md, or checks that they are current.

make_readme.py [--check]

Blocks (between "<!-- generated: NAME -->" and "<!-- end generated -->"):
  parameters  every key of config/default.yaml: type, default, whether dynamic_reconfigure
              changes it (cfg/BayesStereo.cfg), its comment's first sentence
  accuracy    the default model's rows of docs/results.md, "What the node publishes"
  speed       the shipped default's rows of docs/benchmarks.md (made by `benchmark --write`)
Also checked (and with --check, the blocks being current): the README's topic table against the
topics the node advertises (src/ros/disparity_publisher.cpp), at most 150 lines, the launch
command, the tables and the figures in the first 120. Exits 1, printing what is wrong.
"""
import difflib
import os
import re
import sys

import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(ROOT, "README.md")
MAX_LINES = 150  # a page a ROS user reads in two minutes
FIRST_LINES = 120  # the launch command, the interface tables and the figures come first
BLOCK = re.compile(r"(<!-- generated: (\w+) -->\n)(.*?)(<!-- end generated -->)", re.S)


def read(rel):
    with open(os.path.join(ROOT, rel)) as f:
        return f.read()


def first_sentence(text):
    """Up to the first full stop that ends a sentence (". " before a capital, or the end)."""
    text = " ".join(text.split())
    m = re.match(r"(.+?)\.(\s+(?=[A-Z])|$)", text)
    return (m.group(1) if m else text).rstrip(".") + "."


def yaml_descriptions(text):
    """{key: description}: a key's inline comment, else the comment block right above it."""
    out, block = {}, []
    for line in text.splitlines():
        if line.startswith("#"):
            block.append(line.lstrip("# ").rstrip())
            continue
        m = re.match(r"^(\w+):[^#]*(?:#\s*(.*))?$", line)
        if m:
            inline = m.group(2)
            out[m.group(1)] = (inline.rstrip(".") + ".") if inline else first_sentence(" ".join(block))
        block = []
    return out


def type_name(v):
    return {bool: "bool", int: "int", float: "double", str: "string"}[type(v)]


def parameters():
    text = read("config/default.yaml")
    values = yaml.safe_load(text)
    desc = yaml_descriptions(text)
    live = set(re.findall(r'gen\.add\("(\w+)"', read("cfg/BayesStereo.cfg")))
    rows = ["| parameter | type | default | live | what |", "|---|---|---|---|---|"]
    for key, value in values.items():
        shown = str(value).lower() if isinstance(value, bool) else value
        rows.append("| `%s` | %s | `%s` | %s | %s |" % (
            key, type_name(value), shown, "yes" if key in live else "", desc[key].replace("|", "/")))
    return "\n".join(rows) + "\n"


def results_table():
    text = read("docs/results.md")
    commit = re.search(r"\(commit (\w+)\)", text).group(1)
    config = yaml.safe_load(read("config/default.yaml"))
    name = os.path.splitext(os.path.basename(config["model"]))[0]
    fused = bool(config.get("sgbm_fusion", False))  # the rows as the node runs by default
    section = text.split("## What the node publishes", 1)[1].split("\n## ", 1)[0]
    pairs = {"Middlebury 2001-2006": re.search(r"of (\d+) pairs", text).group(1),
             "KITTI 2012": re.search(r"## KITTI 2012 \((\d+) training pairs\)", text).group(1)}
    rows = ["| set (pairs) | network input | >1 px % | >3 px % | MAE px | ±1σ / ±2σ % (75.7 / 94.1) "
            "| SGBM at native size: >1 / >3 px %, MAE |", "|---|---|---|---|---|---|---|"]
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 13 or cells[2] != "`%s`" % name or ("SGBM fusion" in cells[3]) != fused:
            continue
        rows.append("| %s (%s) | %s | %s | %s | %s | %s | %s |" % (
            cells[0], pairs.get(cells[0], "?"), cells[1], cells[5], cells[6], cells[7], cells[8],
            cells[12]))
    if len(rows) < 4:
        raise SystemExit("make_readme: docs/results.md has no rows of the default model " + name)
    return ("`docs/results.md` at commit `%s`, T = 8, MC mode, `%s`%s; errors at the pair's own "
            "resolution, GT < 96 px:\n\n" % (commit, name, " with `sgbm_fusion`" if fused else "")) + "\n".join(rows) + "\n"


def speed_table():
    text = read("docs/benchmarks.md")
    if "Made by `benchmark" not in text:
        raise SystemExit("make_readme: docs/benchmarks.md was not made by benchmark")
    head = re.search(r"Measured (\S+)(?: at commit `(\w+)`)?\. Made by `benchmark[^`]*` on ([^,]+), "
                     r"(\d+) cores", text)
    date, commit, cpu, cores = head.groups()
    cols = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 8 or not re.match(r"\d+x\d+$", cells[0]):
            continue
        what = cells[1]
        key = ("SGBM" if what.startswith("SGBM") else "one forward" if what == "one forward"
               else "propagation" if what == "frame propagation"
               else "MC T=8" if what.startswith("frame T=8") else None)
        if key and not (key == "MC T=8" and not cells[2].startswith("2 x")):
            cols.setdefault(cells[0], {})[key] = "%.0f" % float(cells[3])
    order = ["SGBM", "one forward", "propagation", "MC T=8"]
    rows = ["| network input | " + " | ".join(order) + " |", "|---|" + "---|" * len(order)]
    for size, c in cols.items():
        rows.append("| %s | %s |" % (size, " | ".join(c.get(k, "") + " ms" for k in order)))
    return ("`docs/benchmarks.md`, %s%s, %s, %s cores; median ms per frame (2 workers):\n\n"
            % (date, " at commit `%s`" % commit if commit else "", cpu.strip(), cores)
            + "\n".join(rows) + "\n")


def advertised_topics():
    src = read("src/ros/disparity_publisher.cpp")
    return set(re.findall(r'advertise(?:<[\w:]+>)?\("([\w/]+)"', src))


def readme_topics(text):
    section = text.split("### Published", 1)[1].split("\n### ", 1)[0]
    return set(t for row in re.findall(r"^\| ([^|]+) \|", section, re.M)
               for t in re.findall(r"`([\w/]+)`", row))


GENERATORS = {"parameters": parameters, "accuracy": results_table, "speed": speed_table}


def main(argv):
    check = "--check" in argv[1:]
    with open(README) as f:
        old = f.read()
    new = BLOCK.sub(lambda m: m.group(1) + GENERATORS[m.group(2)]() + m.group(4), old)
    problems = []
    if set(m.group(2) for m in BLOCK.finditer(old)) != set(GENERATORS):
        problems.append("README.md must hold one block of each of: " + ", ".join(GENERATORS))
    topics, listed = advertised_topics(), readme_topics(old)
    for t in sorted(topics - listed):
        problems.append("the node advertises `%s` but README's topic table does not list it" % t)
    for t in sorted(listed - topics - {"/diagnostics"}):
        problems.append("README's topic table lists `%s`, which the node does not advertise" % t)
    lines = new.splitlines()
    if len(lines) > MAX_LINES:
        problems.append("README.md has %d lines (at most %d)" % (len(lines), MAX_LINES))
    head = "\n".join(lines[:FIRST_LINES])
    for needle in ["roslaunch bayes_stereo", "### Published", "<!-- generated: parameters -->"] + [
            "<!-- generated: %s -->" % g for g in ("accuracy", "speed")]:
        if needle not in head:
            problems.append("%r is not in README.md's first %d lines" % (needle, FIRST_LINES))
    if head.count("<!-- end generated -->") < len(GENERATORS):
        problems.append("the generated tables do not all end in the first %d lines" % FIRST_LINES)
    if check:
        if new != old:
            problems.append("README.md's generated blocks are stale (run scripts/make_readme.py):\n"
                            + "".join(difflib.unified_diff(old.splitlines(True),
                                                           new.splitlines(True), "README.md",
                                                           "generated")))
    elif new != old:
        with open(README, "w") as f:
            f.write(new)
        print("make_readme: README.md updated")
    for p in problems:
        print("make_readme: " + p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
