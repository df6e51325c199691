#!/usr/bin/env python3
"""funclen.py - lengths of C functions, longest first.

usage: scripts/funclen.py [--over N] FILE...

A function is a '{' alone at column 0 after its signature and runs to the
next '}' at column 0 (the style of this tree, STYLE.md); the length counts
the lines from the signature's first line to the closing brace.
"""
import re
import sys


def functions(path):
    lines = open(path, encoding="utf-8", errors="replace").read().split("\n")
    out = []
    i = 0
    while i < len(lines):
        if lines[i] == "{":
            # the signature: back up to the line that starts it (column 0, not a comment)
            j = i - 1
            while j > 0 and (lines[j].startswith((" ", "\t")) or lines[j].endswith(",")) \
                    and not re.match(r"^[A-Za-z_]", lines[j]):
                j -= 1
            sig = lines[j]
            m = re.search(r"([A-Za-z_][A-Za-z0-9_]*)\s*\(", sig)
            k = i + 1
            while k < len(lines) and lines[k] != "}" and not lines[k].startswith("};"):
                k += 1
            if m and "=" not in sig.split("(")[0]:
                out.append((k - j + 1, path, j + 1, m.group(1)))
            i = k
        i += 1
    return out


def main(argv):
    over = 0
    if len(argv) > 1 and argv[0] == "--over":
        over = int(argv[1])
        argv = argv[2:]
    rows = []
    for p in argv:
        rows += functions(p)
    rows.sort(reverse=True)
    for n, p, line, name in rows:
        if n > over:
            print(f"{n:5d}  {p}:{line}  {name}")


if __name__ == "__main__":
    main(sys.argv[1:])
