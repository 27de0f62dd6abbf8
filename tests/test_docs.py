"""Every Rust item docs/pipeline.md names (`pourit_crate::module::Item::member` in backticks)
exists in the sources: the newcomer's walk from each shell through the frame loop to the command
cannot go stale silently.

The resolver follows `mod` declarations from the crate root (lib.rs or main.rs) to the file of
the last module named (and a `pub use child::..` re-export there to the child's file), then
looks for the item's definition there (fn, struct, enum, trait,
const, static, type) and for each member after it (a fn, or an enum variant).
"""
from __future__ import annotations

import re
from pathlib import Path

from rust_tools import REPO

NAME = re.compile(r"`(pourit_[a-z]+(?:::[A-Za-z_][A-Za-z0-9_]*)+)`")
DOCS = ["docs/pipeline.md"]


def _crate_root(crate: str) -> Path | None:
    src = REPO / "crates" / crate.replace("_", "-") / "src"
    for root in ("lib.rs", "main.rs"):
        if (src / root).is_file():
            return src / root
    return None


def _reexported_from(file: Path, mod_dir: Path, item: str) -> Path:
    """The file that defines `item` when `file` only re-exports it from a child module
    (`pub use section::*;`, `pub use spec::{ModelSpec, ..};`); else `file`."""
    text = file.read_text()
    if re.search(rf"\b(fn|struct|enum|trait|const|static|type)\s+{item}\b", text):
        return file
    for m in re.finditer(r"^pub use ([a-z_][a-z0-9_]*)::(\*|\{[^}]*\}|[A-Za-z_][A-Za-z0-9_]*);", text, re.M):
        names = m.group(2).strip("{}").replace(" ", "").split(",")
        if m.group(2) == "*" or item in names:
            child = mod_dir / f"{m.group(1)}.rs"
            if child.is_file() and re.search(rf"\b(fn|struct|enum|trait|const|static|type)\s+{item}\b", child.read_text()):
                return child
    return file


def resolve(name: str) -> str | None:
    """None when `name` exists, else why not."""
    parts = name.split("::")
    file = _crate_root(parts[0])
    if file is None:
        return f"no crate {parts[0]}"
    mod_dir = file.parent
    i = 1
    while i < len(parts):
        seg = parts[i]
        if not re.search(rf"^\s*(pub(\([a-z]+\))?\s+)?mod\s+{seg}\s*;", file.read_text(), re.M):
            break
        found = [p for p in (mod_dir / f"{seg}.rs", mod_dir / seg / "mod.rs") if p.is_file()]
        if not found:
            return f"module {seg} declared in {file.relative_to(REPO)} has no file"
        file, mod_dir = found[0], mod_dir / seg
        i += 1
    items = parts[i:]
    if not items:
        return None
    file = _reexported_from(file, mod_dir, items[0])
    text = file.read_text()
    where = file.relative_to(REPO)
    head = re.search(rf"\b(fn|struct|enum|trait|const|static|type)\s+{items[0]}\b", text)
    if head is None:
        return f"{items[0]} is not defined in {where}"
    for member in items[1:]:
        fn = re.search(rf"\bfn\s+{member}\b", text)
        variant = head.group(1) == "enum" and re.search(rf"^\s*{member}\b\s*[({{,]", text[head.end():], re.M)
        if not (fn or variant):
            return f"{items[0]} in {where} has no fn or variant {member}"
    return None


def names(doc: str) -> list[str]:
    return sorted(set(NAME.findall((REPO / doc).read_text())))


def test_the_resolver_finds_real_items_and_refuses_made_up_ones():
    assert resolve("pourit_runtime::frame_loop::FrameLoop::arrive") is None
    assert resolve("pourit_runtime::frame_loop::Schedule::Recorded") is None
    assert resolve("pourit_core::pipeline::Pipeline::process") is None
    assert resolve("pourit_cli::commands::replay::run") is None
    assert "no fn or variant" in resolve("pourit_runtime::frame_loop::FrameLoop::arrive_twice")
    assert "not defined" in resolve("pourit_runtime::frame_loop::FrameLoops")
    assert "not defined" in resolve("pourit_runtime::no_such_module::Thing")
    assert resolve("pourit_nothing::x") == "no crate pourit_nothing"


def test_every_name_the_pipeline_walk_uses_exists():
    for doc in DOCS:
        found = names(doc)
        # The walk names both shells, the loop, the processor, the pipeline and the sinks.
        assert len(found) >= 40, found
        for must in ("pourit_daemon::", "pourit_cli::commands::replay::", "pourit_runtime::frame_loop::", "pourit_core::pipeline::"):
            assert any(n.startswith(must) for n in found), must
        missing = {n: why for n in found if (why := resolve(n))}
        assert missing == {}, f"{doc} names items that do not exist: {missing}"


def test_the_crate_picture_is_the_dependency_graph():
    """docs/README.md's list of each crate's project dependencies equals cargo's (normal
    dependencies), and every crate depends only on crates of a lower layer of its picture."""
    import json
    import subprocess

    text = (REPO / "docs/README.md").read_text()
    block = text.split("<!-- crate-deps -->")[1].split("<!-- /crate-deps -->")[0]
    doc = {}
    for line in block.strip().splitlines():
        name, deps = line.lstrip("- ").split(":", 1)
        doc[name.strip()] = set() if deps.strip() == "(none)" else {d.strip() for d in deps.split(",")}
    meta = json.loads(subprocess.run(["cargo", "metadata", "--no-deps", "--format-version", "1", "--offline"], cwd=REPO,
                                     capture_output=True, text=True, check=True).stdout)
    cargo = {p["name"]: {d["name"] for d in p["dependencies"] if d["name"].startswith("pourit-") and d["kind"] is None}
             for p in meta["packages"]}
    assert doc == cargo
    layer = {}
    for line in text.split("```")[1].splitlines():
        if line.startswith("layer "):
            n = int(line.split()[1])
            for word in line.split()[2:]:
                if word.startswith("pourit-"):
                    layer[word] = n
    assert set(layer) == set(cargo)
    for crate, deps in cargo.items():
        assert all(layer[d] < layer[crate] for d in deps), (crate, deps)


def test_no_committed_file_names_a_machine_path():
    """No tracked file, text or binary (the shipped ONNX models, the sample recording), carries
    an absolute path of the machine that made it: the exporter's per-node stack traces and the
    quantiser's calibration folder once did (pourit_train.export.strip_provenance, portable_path)."""
    import subprocess

    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout.split(b"\0")
    roots = {str(REPO).encode(), b"/work/", b"/root/", b"/home/", b"/Users/"}
    found = []
    for name in filter(None, files):
        path = REPO / name.decode()
        if not path.is_file() or path.name == "test_docs.py":
            continue
        data = path.read_bytes()
        found += [f"{name.decode()}: {r.decode()}" for r in roots if r in data]
    assert not found, found


def test_no_import_cycle_inside_any_crate():
    """Inside each crate the modules' imports form no cycle (scripts/module-cycles.py: a module
    is a file under src/, tests and the crate root left out), and the checker finds a cycle when
    there is one: two modules of a scratch crate that name each other."""
    import importlib.util
    import sys
    import tempfile

    spec = importlib.util.spec_from_file_location("module_cycles", REPO / "scripts" / "module-cycles.py")
    mc = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mc
    spec.loader.exec_module(mc)
    found = {crate: comps for crate, comps in mc.report().items() if comps}
    assert not found, found
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "src"
        (src / "b").mkdir(parents=True)
        (src / "lib.rs").write_text("pub mod a;\npub mod b;\npub mod c;\n")
        (src / "a.rs").write_text("use crate::b::inner::Thing;\n#[cfg(test)]\nmod tests { use crate::c::X; }\n")
        (src / "b" / "mod.rs").write_text("pub mod inner;\n")
        (src / "b" / "inner.rs").write_text("pub struct Thing;\nfn f() -> super::super::a::A { todo!() }\n")
        (src / "c.rs").write_text("use crate::{a::A, b};\n")
        g = mc.edges(mc.modules(src))
        assert mc.cycles(g) == [[("a",), ("b", "inner")]], g


def test_shell_functions_are_short_and_the_daemon_main_is_thin():
    """The shells only dispatch (ripgrep's style): no function of pourit-cli or pourit-daemon
    reaches 80 lines, and the daemon's main.rs stays under 200 (the work is in intake, serve,
    the runtime and the library crates)."""
    fn_start = re.compile(r"^(\s*)(?:pub(?:\([a-z]+\))? )?(?:async )?fn (\w+)")
    long = []
    for crate in ("pourit-cli", "pourit-daemon"):
        for f in sorted((REPO / "crates" / crate / "src").rglob("*.rs")):
            lines = f.read_text().split("\n")
            for i, line in enumerate(lines):
                m = fn_start.match(line)
                if not m or line.rstrip().endswith(";"):
                    continue
                end = next((j for j in range(i + 1, len(lines)) if lines[j] == m.group(1) + "}"), None)
                if end is not None and end - i + 1 >= 80:
                    long.append(f"{f.relative_to(REPO)}: {m.group(2)} {end - i + 1} lines")
    assert not long, long
    main = (REPO / "crates" / "pourit-daemon" / "src" / "main.rs").read_text().count("\n")
    assert main < 200, main
