#!/usr/bin/env python3
"""The structure rules of docs/ARCHITECTURE.md that neither the compiler nor clippy checks.

1. No file holds more than MAX_LINES lines of non-test code.
2. No import circle between the modules of any crate:

For every crate (`<dir>/src`, lib and binaries), and inside every folder module, the sibling
modules form a graph: an edge a -> b when a file of module a names `crate::b` (or, in a child
of the same parent, `super::b`). A parent and its own children are not compared (the parent
declares and glues them). Any cycle among siblings fails, printed with its path.

Test code is left out: `tests/`, `#[cfg(test)] mod tests` blocks and files named tests.rs.
Usage: check-structure.py [CRATE_DIR...] (default: every workspace crate with a src/).
(Functions over 120 lines are clippy's `too_many_lines`, run by scripts/test.sh.)
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MAX_LINES = 600
MOD_DECL = re.compile(r"^\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+([a-z_][a-z0-9_]*)\s*;", re.M)
CRATE_PATH = re.compile(r"\bcrate::([a-z_][a-z0-9_]*)")
SUPER_PATH = re.compile(r"\bsuper::([a-z_][a-z0-9_]*)")
GROUPED_CRATE = re.compile(r"\bcrate::\{([^}]*)\}", re.S)


def strip_tests(text: str) -> str:
    """Drops `#[cfg(test)] mod name { ... }` blocks (brace-matched) and comments."""
    text = re.sub(r"//[^\n]*", "", text)
    out, i = [], 0
    pattern = re.compile(r"#\[cfg\(test\)\]\s*(?:pub\s+)?mod\s+\w+\s*\{")
    while True:
        m = pattern.search(text, i)
        if not m:
            out.append(text[i:])
            break
        out.append(text[i : m.start()])
        depth, j = 1, m.end()
        while j < len(text) and depth:
            depth += {"{": 1, "}": -1}.get(text[j], 0)
            j += 1
        i = j
    return "".join(out)


class Module:
    def __init__(self, name: str, file: Path):
        self.name, self.file = name, file
        self.children: dict[str, "Module"] = {}

    def dir(self) -> Path:
        if self.file.name in ("mod.rs", "lib.rs", "main.rs"):
            return self.file.parent
        return self.file.with_suffix("")

    def files(self):
        """This module's file and every descendant's."""
        yield self.file
        for child in self.children.values():
            yield from child.files()


def load(name: str, file: Path) -> Module:
    module = Module(name, file)
    text = strip_tests(file.read_text())
    for child in MOD_DECL.findall(text):
        if child == "tests":
            continue
        for candidate in (module.dir() / f"{child}.rs", module.dir() / child / "mod.rs"):
            if candidate.exists():
                module.children[child] = load(child, candidate)
                break
    return module


def references(module: Module, siblings: set[str], parent_path: list[str]) -> set[str]:
    """The siblings that any file of `module` names."""
    found = set()
    for file in module.files():
        text = strip_tests(file.read_text())
        names = set()
        if not parent_path:  # children of the crate root: crate::x
            names |= set(CRATE_PATH.findall(text))
            for group in GROUPED_CRATE.findall(text):
                names |= {g.strip().split("::")[0] for g in group.split(",") if g.strip()}
        else:  # children of crate::a::b: crate::a::b::x
            prefix = "crate::" + "::".join(parent_path) + "::"
            names |= set(re.findall(re.escape(prefix) + r"([a-z_][a-z0-9_]*)", text))
        if file == module.file or file.parent == module.dir():
            pass
        # `super::x` in this module's own file means a sibling.
        if file == module.file:
            names |= set(SUPER_PATH.findall(text))
        found |= names & siblings
    found.discard(module.name)
    return found


def cycles(parent: Module, path: list[str], problems: list[str]):
    siblings = set(parent.children)
    graph = {name: references(child, siblings, path) for name, child in parent.children.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                loop = stack[stack.index(nxt) :] + [nxt]
                problems.append(f"{parent.file}: import circle " + " -> ".join(loop))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    for name, child in parent.children.items():
        cycles(child, path + [name], problems)


def main() -> int:
    dirs = [Path(d) for d in sys.argv[1:]] or sorted(
        p.parent.parent for p in ROOT.glob("*/src/lib.rs")
    ) + sorted({p.parent.parent for p in ROOT.glob("*/src/main.rs")})
    problems: list[str] = []
    for crate in dict.fromkeys(dirs):
        # The system-test crate is test code, its src/ included.
        for file in [] if crate.name == "tests" else sorted((crate / "src").rglob("*.rs")):
            if file.name == "tests.rs" or "tests" in file.relative_to(crate / "src").parts[:-1]:
                continue
            lines = strip_tests(file.read_text()).count("\n")
            if lines > MAX_LINES:
                problems.append(f"{file}: {lines} lines of non-test code (at most {MAX_LINES})")
        for root in ("lib.rs", "main.rs"):
            file = crate / "src" / root
            if file.exists():
                cycles(load("crate", file), [], problems)
    for problem in problems:
        print(f"structure: {problem}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
