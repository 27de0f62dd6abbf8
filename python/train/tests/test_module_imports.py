"""The package's import graph: no module imports one that imports it back (lazy imports inside
functions count; the body of ``if __name__ == "__main__":`` does not, it runs only as the program),
and rendering needs numpy and pillow only (torch stays an optional extra)."""

import ast
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "pourit_train"


def _imports(path: Path, name: str, modules: set) -> set:
    tree = ast.parse(path.read_text())
    main_blocks = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test)
                   for n in ast.walk(node)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in main_blocks or not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            base = ("pourit_train" + (f".{node.module}" if node.module else "")) if node.level else (node.module or "")
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        out |= {n for n in names if n in modules and n != name}
    return out


def test_no_import_cycles():
    files = {("pourit_train" if p.stem == "__init__" else f"pourit_train.{p.stem}"): p for p in PKG.glob("*.py")}
    graph = {m: _imports(p, m, set(files)) for m, p in files.items()}
    for start in graph:  # depth-first search for a path back to start
        stack, seen = [(start, [start])], set()
        while stack:
            m, path = stack.pop()
            for n in graph[m]:
                assert n != start, "import cycle: " + " -> ".join(path + [n])
                if n not in seen:
                    seen.add(n)
                    stack.append((n, path + [n]))


def test_rendering_does_not_import_torch():
    code = ("import sys, pourit_train.render_cli, pourit_train.composite, pourit_train.postprocess; "
            "print(sorted(m for m in ('torch', 'scipy', 'skimage') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
