#!/usr/bin/env python3
"""Lists import circles between the files of each crate: file A uses file B and B uses A,
directly or around a longer loop. Exit 1 when there is one (`.ci/run` calls it).

    python3 scripts/import_circles.py crates/*/src src
    python3 scripts/import_circles.py --self-test     # checks the checker on made-up crates

A file's uses are its `crate::`, `super::` and `self::` paths (in `use` lines, brace groups
included, and in code), each resolved to the file of the longest module prefix that exists
(`a/b.rs`, `a/b/mod.rs`, `a.rs`, ...). Comments are skipped. A module root (`lib.rs`,
`main.rs`, `mod.rs`) that declares and re-exports its children is structure, not a circle:
a loop counts only when it holds two files that are not roots. Text-level, like any such
count: a path inside a string is counted too.
"""
import os
import re
import sys

ROOTS = ("lib.rs", "main.rs", "mod.rs")
PREFIXED = re.compile(r"\b(crate|super|self)((?:\s*::\s*[A-Za-z_][A-Za-z0-9_]*)+)")
GROUP = re.compile(r"\buse\s+(crate|super|self)((?:::[A-Za-z_][A-Za-z0-9_]*)*)::\{", re.S)


def strip_comments(text):
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def module_path(src_dir, file):
    parts = os.path.relpath(file, src_dir)[: -len(".rs")].split(os.sep)
    if parts[-1] in ("lib", "main", "mod"):
        parts = parts[:-1]
    return parts


def file_for(src_dir, module):
    """The file of the longest prefix of `module` that is a file of this crate."""
    for n in range(len(module), 0, -1):
        base = os.path.join(src_dir, *module[:n])
        for candidate in (base + ".rs", os.path.join(base, "mod.rs")):
            if os.path.isfile(candidate):
                return candidate
    for root in ("lib.rs", "main.rs"):
        candidate = os.path.join(src_dir, root)
        if os.path.isfile(candidate):
            return candidate
    return None


def group_items(text, start):
    """The paths of a `use x::{...}` group whose `{` is at `start`, nested groups expanded."""
    depth, i, items, current, stack = 0, start, [], "", []
    while i < len(text):
        c = text[i]
        if c == "{":
            depth += 1
            stack.append(current.strip())
            current = ""
        elif c == "}":
            if current.strip():
                items.append("::".join(p for p in stack[1:] + [current.strip()] if p))
            current = ""
            stack.pop()
            depth -= 1
            if depth == 0:
                break
        elif c == ",":
            if current.strip():
                items.append("::".join(p for p in stack[1:] + [current.strip()] if p))
            current = ""
        else:
            current += c
        i += 1
    out = []
    for item in items:
        item = item.split(" as ")[0].replace(" ", "").replace("\n", "")
        item = item.rstrip(":")
        if item and item not in ("self", "*"):
            out.append([p for p in item.split("::") if p and p not in ("self", "*")])
    return out


def resolve(me, kind, segments):
    if kind == "crate":
        return segments
    if kind == "self":
        return me + segments
    up = 1
    while segments and segments[0] == "super":
        up, segments = up + 1, segments[1:]
    return me[: max(0, len(me) - up)] + segments


def uses(src_dir, file):
    me = module_path(src_dir, file)
    # A root file's `self`/`super` are those of the module it is the root of.
    text = strip_comments(open(file, encoding="utf-8", errors="replace").read())
    found = set()
    for m in GROUP.finditer(text):
        head = [p for p in m.group(2).split("::") if p]
        for item in group_items(text, m.end() - 1):
            module = resolve(me, m.group(1), head + item)
            found.add(file_for(src_dir, module))
    for m in PREFIXED.finditer(text):
        segments = [p.strip() for p in m.group(2).split("::") if p.strip()]
        found.add(file_for(src_dir, resolve(me, m.group(1), segments)))
    found.discard(None)
    found.discard(file)
    return found


def strongly_connected(graph):
    index, low, on_stack, stack, groups, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            groups.append(group)

    sys.setrecursionlimit(100000)
    for v in list(graph):
        if v not in index:
            visit(v)
    return groups


def main(dirs):
    circles = 0
    for src_dir in dirs:
        files = [
            os.path.join(d, f)
            for d, _, names in os.walk(src_dir)
            for f in names
            if f.endswith(".rs")
        ]
        graph = {f: uses(src_dir, f) for f in files}
        for group in strongly_connected(graph):
            plain = sorted(f for f in group if os.path.basename(f) not in ROOTS)
            if len(plain) > 1:
                circles += 1
                print("circle: " + ", ".join(os.path.relpath(f) for f in plain))
    print(f"{circles} import circle(s)")
    return 1 if circles else 0


def self_test():
    """Made-up crates whose circles are known: the checker must find exactly those."""
    import tempfile

    cases = {
        # name: ({file: text}, circles expected)
        "two files": ({"lib.rs": "mod a; mod b;", "a.rs": "use crate::b::B;",
                       "b.rs": "pub struct B; fn f() { crate::a::g() }"}, 1),
        "a loop of three": ({"lib.rs": "", "a.rs": "use crate::b::X;", "b.rs": "use crate::c::Y;",
                             "c.rs": "use crate::{a::Z};"}, 1),
        "siblings through super": ({"lib.rs": "", "m/mod.rs": "", "m/a.rs": "use super::b::B;",
                                    "m/b.rs": "use super::{a::{self, A}};"}, 1),
        "a child using its root": ({"lib.rs": "mod a; use crate::a::run;",
                                    "a.rs": "use crate::Shared;"}, 0),
        "one way": ({"lib.rs": "", "a.rs": "use crate::b::B;", "b.rs": "// crate::a::A\n"}, 0),
    }
    failed = 0
    for name, (files, expected) in cases.items():
        with tempfile.TemporaryDirectory() as d:
            for rel, text in files.items():
                os.makedirs(os.path.dirname(os.path.join(d, rel)), exist_ok=True)
                with open(os.path.join(d, rel), "w") as f:
                    f.write(text)
            graph = {os.path.join(d, r): uses(d, os.path.join(d, r)) for r in files}
            found = sum(
                1
                for g in strongly_connected(graph)
                if len([f for f in g if os.path.basename(f) not in ROOTS]) > 1
            )
        if found != expected:
            failed += 1
            print(f"self-test {name!r}: {found} circle(s), expected {expected}")
    print(f"self-test: {len(cases) - failed} of {len(cases)} made-up crates as expected")
    return 1 if failed else 0


if __name__ == "__main__":
    if sys.argv[1:] == ["--self-test"]:
        sys.exit(self_test())
    sys.exit(main(sys.argv[1:]))
