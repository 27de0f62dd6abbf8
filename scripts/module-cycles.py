#!/usr/bin/env python3
"""Import cycles between the modules of each crate of the workspace.

A module is a file under a crate's src/ (``foo.rs`` or ``foo/mod.rs`` is module ``foo``,
``foo/bar.rs`` is ``foo::bar``); the crate root (lib.rs, main.rs) is left out, since it declares
and re-exports every module. Module A depends on module B when A's non-test code names a path
``crate::B...`` or ``super::...`` resolving to B (``use`` or inline), B neither A nor one of A's
own descendants. A's ``#[cfg(test)]`` modules are left out: a test may use what it tests.

Prints each crate's cycles (strongly connected components of more than one module, with one edge
path through each) and exits 1 when there is any. Usage: python scripts/module-cycles.py [--json]
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PATH = re.compile(r"\b(crate|super)((?:::[A-Za-z_][A-Za-z0-9_]*)+)")
USE_GROUP = re.compile(r"\buse\s+(crate|super)((?:::[A-Za-z_][A-Za-z0-9_]*)*)::\{([^;]*)\};", re.S)


def strip_tests(text: str) -> str:
    """The text without `#[cfg(test)]` items (a `mod ... { ... }` block, or one item) and comments."""
    text = re.sub(r"//[^\n]*", "", text)
    out, i = [], 0
    for m in re.finditer(r"#\[cfg\(test\)\]", text):
        if m.start() < i:
            continue
        out.append(text[i:m.start()])
        j = text.find("{", m.end())
        semi = text.find(";", m.end())
        if j < 0 or (0 <= semi < j):
            i = semi + 1 if semi >= 0 else len(text)
            continue
        depth, k = 0, j
        while k < len(text):
            if text[k] == "{":
                depth += 1
            elif text[k] == "}":
                depth -= 1
                if depth == 0:
                    break
            k += 1
        i = k + 1
    out.append(text[i:])
    return "".join(out)


def modules(src: Path) -> dict[tuple[str, ...], Path]:
    mods = {}
    for f in sorted(src.rglob("*.rs")):
        rel = f.relative_to(src).with_suffix("")
        parts = rel.parts
        if parts[-1] == "mod":
            parts = parts[:-1]
        if parts in {("lib",), ("main",)} or not parts:
            continue
        if len(parts) >= 1 and parts[0] in {"bin"}:
            continue
        mods[tuple(parts)] = f
    return mods


def resolve(path: tuple[str, ...], mods: dict) -> tuple[str, ...] | None:
    """The deepest module the path names (its prefix that is a module)."""
    for n in range(len(path), 0, -1):
        if path[:n] in mods:
            return path[:n]
    return None


def edges(mods: dict) -> dict[tuple[str, ...], dict[tuple[str, ...], str]]:
    g: dict = {m: {} for m in mods}
    for m, f in mods.items():
        text = strip_tests(f.read_text())
        paths = []
        for u in USE_GROUP.finditer(text):
            base = u.group(2).strip(":").split("::") if u.group(2) else []
            for item in re.split(r",", u.group(3)):
                item = item.strip().split(" as ")[0].strip()
                if not item:
                    continue
                head = re.match(r"([A-Za-z_][A-Za-z0-9_]*(?:::[A-Za-z_][A-Za-z0-9_]*)*)", item)
                if head:
                    paths.append((u.group(1), [p for p in base if p] + head.group(1).split("::")))
        for p in PATH.finditer(text):
            paths.append((p.group(1), p.group(2).strip(":").split("::")))
        own_dir = m if f.name == "mod.rs" else m[:-1]
        for kind, segs in paths:
            if kind == "crate":
                target = tuple(segs)
            else:
                # super:: from module m: its parent; repeated super:: climbs on.
                base = list(m[:-1])
                while segs and segs[0] == "super":
                    segs = segs[1:]
                    base = base[:-1]
                target = tuple(base + segs)
            t = resolve(target, mods)
            if t is None or t == m or t[: len(m)] == m:
                continue
            g[m].setdefault(t, "::".join(("crate",) + target))
        del own_dir
    return g


def cycles(g: dict) -> list[list[tuple[str, ...]]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in g:
        if v not in index:
            visit(v)
    return out


def report() -> dict[str, list[dict]]:
    result = {}
    for cargo in sorted((REPO / "crates").glob("*/Cargo.toml")):
        src = cargo.parent / "src"
        mods = modules(src)
        g = edges(mods)
        found = []
        for comp in cycles(g):
            names = ["::".join(c) for c in comp]
            links = [f"{'::'.join(a)} -> {'::'.join(b)} ({why})" for a in comp for b, why in g[a].items() if b in comp]
            found.append({"modules": names, "edges": links})
        result[cargo.parent.name] = found
    return result


def main() -> int:
    r = report()
    if "--json" in sys.argv:
        print(json.dumps(r, indent=1))
    bad = {k: v for k, v in r.items() if v}
    for crate, comps in bad.items():
        for c in comps:
            print(f"{crate}: cycle {' <-> '.join(c['modules'])}")
            for e in c["edges"]:
                print(f"    {e}")
    if not bad:
        print(f"no import cycle inside any of {len(r)} crates")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
