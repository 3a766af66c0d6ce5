#!/usr/bin/env python3
"""The crate's floors: every `crate::`, `super::` and `self::` path outside test code, as edges
between modules, checked for import circles and for arrows that climb.

Two graphs are checked:
  * files: one node per source file (`render::trace`, `octree`, `lib`), an edge where one file
    names an item of another (a `use` line or an inline path such as `crate::a::b(...)`);
  * floors: one node per top-level module (`render`, `format`, ...), an edge where any file of
    one names any file of another. Every edge must go down the FLOORS list below (or stay on one
    floor between different modules only when FLOORS puts them there and no circle forms).

Test code (`#[cfg(test)]` items) is left out: tests may reach anywhere. Comments, strings and
character literals are stripped first, so a doc link such as [`crate::io`] is not an edge.

Run from the repository root: `python3 scripts/check-layers.py` (exit 1 on a circle or a climb;
`--graph` prints the edges).
"""
import os
import re
import sys

# Bottom to top. A module may use modules on its own floor's left or on any lower floor.
FLOORS = [
    ["text", "version", "math", "progress", "error", "limits"],
    ["io", "ellipsoid"],
    ["texel", "patches"],
    ["mesh", "format"],
    ["voxelize", "map"],
    ["filter"],
    ["render"],
    ["export", "inspect", "samples"],
    ["load"],
    ["steps"],
    ["build"],
    ["bench"],
    ["fuzz"],
]

SRC = "src"


def module_of(path):
    rel = os.path.relpath(path, SRC)[:-3].split(os.sep)
    if rel[-1] == "mod":
        rel = rel[:-1]
    if rel == ["lib"]:
        return ()
    return tuple(rel)


def strip(text):
    """Comments, strings and char literals out; newlines kept."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    if text[i] == "\n":
                        out.append("\n")
                    i += 1
        elif c == "r" and re.match(r'r#*"', text[i:i + 20]) and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            m = re.match(r'r(#*)"', text[i:])
            end = '"' + m.group(1)
            j = text.find(end, i + len(m.group(0)))
            j = n if j < 0 else j + len(end)
            out.append('""' + "\n" * text.count("\n", i, j))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append('""' + "\n" * text.count("\n", i, j))
            i = j + 1
        elif c == "'":
            m = re.match(r"'(\\.[^']*|[^\\'])'", text[i:])
            if m:
                out.append("' '")
                i += len(m.group(0))
            else:
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def drop_tests(text):
    """Removes every item under `#[cfg(test)]`: up to its matching brace, or its semicolon."""
    while True:
        m = re.search(r"#\[cfg\(test\)\]", text)
        if not m:
            return text
        i = m.end()
        while i < len(text) and text[i] not in "{;":
            i += 1
        if i < len(text) and text[i] == "{":
            depth = 0
            while i < len(text):
                if text[i] == "{":
                    depth += 1
                elif text[i] == "}":
                    depth -= 1
                    if depth == 0:
                        break
                i += 1
        text = text[: m.start()] + "\n" * text.count("\n", m.start(), i + 1) + text[i + 1:]


def expand_use(tree):
    """`a::{b, c::{d, e}}` -> ["a::b", "a::c::d", "a::c::e"]."""
    tree = re.sub(r"\s+", "", tree)
    depth, start = 0, None
    for i, c in enumerate(tree):
        if c == "{":
            if depth == 0:
                start = i
            depth += 1
        elif c == "}":
            depth -= 1
            if depth == 0:
                head, inner, tail = tree[:start], tree[start + 1:i], tree[i + 1:]
                parts, d, s = [], 0, 0
                for j, ch in enumerate(inner):
                    if ch in "{":
                        d += 1
                    elif ch == "}":
                        d -= 1
                    elif ch == "," and d == 0:
                        parts.append(inner[s:j])
                        s = j + 1
                parts.append(inner[s:])
                result = []
                for p in parts:
                    if p:
                        result += expand_use(head + p + tail)
                return result
    return [tree.split(" as ")[0]]


def paths_in(text):
    """Every path starting crate::, super:: or self:: (use trees expanded), with its line."""
    found = []
    for m in re.finditer(r"\buse\s+([^;]*);", text):
        line = text.count("\n", 0, m.start()) + 1
        for p in expand_use(m.group(1)):
            p = re.sub(r"as\w+$", "", p) if "::" in p else p
            if p.split("::")[0] in ("crate", "super", "self"):
                found.append((p, line))
    no_use = re.sub(r"\buse\s+[^;]*;", lambda m: "\n" * m.group(0).count("\n"), text)
    for m in re.finditer(r"\b(?:crate|super|self)(?:\s*::\s*\w+)+", no_use):
        line = no_use.count("\n", 0, m.start()) + 1
        found.append((re.sub(r"\s+", "", m.group(0)), line))
    return found


def resolve(path, here, modules, reexports):
    parts = path.split("::")
    if parts[0] == "crate":
        base, rest = (), parts[1:]
    else:
        # `self` is the module itself (a mod.rs module's is its folder); `super` its parent.
        base = here
        while parts and parts[0] in ("super", "self"):
            if parts[0] == "super":
                base = base[:-1]
            parts = parts[1:]
        rest = parts
    best = base
    for k in range(1, len(rest) + 1):
        cand = base + tuple(rest[:k])
        if cand in modules:
            best = cand
        else:
            break
    if best == () and rest and rest[0] in reexports:
        return reexports[rest[0]]
    return best


def main():
    files = []
    for root, _, names in os.walk(SRC):
        for name in names:
            if name.endswith(".rs"):
                files.append(os.path.join(root, name))
    files.sort()
    modules = {module_of(f): f for f in files}
    texts = {module_of(f): drop_tests(strip(open(f, encoding="utf-8").read())) for f in files}
    reexports = {}
    # What lib.rs re-exports (`pub use error::{Error, Result}`): `crate::Error` is `error`'s.
    for p, _ in paths_in(texts[()]):
        target = resolve(p, (), modules, {})
        if target != ():
            reexports[p.split("::")[-1]] = target
    edges = {}
    for mod, text in texts.items():
        for p, line in paths_in(text):
            target = resolve(p, mod, modules, reexports)
            if target != mod and target != () and mod[: len(target)] != target:
                edges.setdefault((mod, target), []).append(line)
            elif target != mod and target != () and mod[: len(target)] == target:
                # A child naming an item of its own parent module file (mod.rs) is an edge too.
                if target in modules:
                    edges.setdefault((mod, target), []).append(line)
    def name(m):
        return m if isinstance(m, str) else "::".join(m) or "lib"

    if "--graph" in sys.argv:
        for (a, b), lines in sorted(edges.items()):
            print(f"{name(a)} -> {name(b)}  ({modules[a]}:{lines[0]})")
    problems = []

    def cycles(graph_edges, label):
        graph = {}
        for a, b in graph_edges:
            graph.setdefault(a, set()).add(b)
        state, stack = {}, []

        def visit(v):
            state[v] = 1
            stack.append(v)
            for w in sorted(graph.get(v, ())):
                if state.get(w) == 1:
                    cyc = stack[stack.index(w):] + [w]
                    problems.append(f"circle ({label}): " + " -> ".join(name(c) for c in cyc))
                elif w not in state:
                    visit(w)
            stack.pop()
            state[v] = 2

        for v in sorted(graph):
            if v not in state:
                visit(v)

    cycles(edges.keys(), "files")
    floor_of = {}
    for i, floor in enumerate(FLOORS):
        for j, m in enumerate(floor):
            floor_of[m] = (i, j)
    top_edges = {}
    for (a, b), lines in edges.items():
        if a and b and a[0] != b[0]:
            top_edges.setdefault((a[0], b[0]), (a, b, lines[0]))
    cycles(top_edges.keys(), "modules")
    for (ta, tb), (a, b, line) in sorted(top_edges.items()):
        for t in (ta, tb):
            if t not in floor_of:
                problems.append(f"module `{t}` is on no floor of scripts/check-layers.py")
                floor_of[t] = (len(FLOORS), 0)
        if floor_of[tb] >= floor_of[ta]:
            problems.append(
                f"upward arrow: {name(a)} -> {name(b)} ({modules[a]}:{line}); "
                f"`{ta}` sits below `{tb}`"
            )
    for p in dict.fromkeys(problems):
        print(p)
    if problems:
        sys.stdout.flush()
        print(f"check-layers: {len(set(problems))} problem(s)", file=sys.stderr)
        return 1
    print(f"check-layers: {len(edges)} edges between {len(modules)} files, no circle, none climbs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
