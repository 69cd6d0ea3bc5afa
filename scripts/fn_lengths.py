#!/usr/bin/env python3
"""The longest functions of some crates' sources (tests left out): `scripts/fn_lengths.py
learner local actor [--top 5]`. Lines from a `fn` line to its closing brace, counted by
brace depth outside strings, chars and comments."""
import pathlib, re, sys

def functions(path):
    lines = path.read_text().split("\n")
    out, i = [], 0
    while i < len(lines):
        line = lines[i]
        if line.strip().startswith("#[cfg(test)]"):
            break  # a module's tests come last
        m = re.match(r"\s*(pub(\([^)]*\))?\s+)?(const\s+|async\s+|unsafe\s+)*fn\s+(\w+)", line)
        if not m:
            i += 1
            continue
        depth, started, j = 0, False, i
        while j < len(lines):
            text = re.sub(r'"(\\.|[^"\\])*"', '""', lines[j].split("//")[0])
            text = re.sub(r"'(\\.|[^'\\])'", "''", text)
            for ch in text:
                if ch == "{":
                    depth, started = depth + 1, True
                elif ch == "}":
                    depth -= 1
            if started and depth <= 0:
                break
            if not started and text.rstrip().endswith(";"):
                break  # a declaration without a body
            j += 1
        if started:
            out.append((j - i + 1, f"{path}:{i + 1}", m.group(4)))
        i += 1
    return out

args = [a for a in sys.argv[1:] if not a.startswith("--")]
top = int(sys.argv[sys.argv.index("--top") + 1]) if "--top" in sys.argv else 3
args = [a for a in args if not a.isdigit()]
for crate in args:
    fns = [f for p in sorted(pathlib.Path(crate, "src").rglob("*.rs")) for f in functions(p)]
    fns.sort(reverse=True)
    print(f"{crate}: " + "; ".join(f"{n} lines {name} ({loc})" for n, loc, name in fns[:top]))
