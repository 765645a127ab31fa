"""The layout as measured: modules per folder, the largest modules, the package import graph and the
module-level import cycles, as Markdown (``docs/architecture.md`` quotes it)::

    .venv/bin/python scripts/layout_report.py [--root DIR] [--packages a,b,...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from harness.imports import SOURCE_PACKAGES, cycles, graph, modules, package_graph
from harness.paths import ROOT


def report(root: Path, packages: list[str]) -> dict:
    """The figures of the tree at ``root``: folders, sizes, package edges, cycles."""
    mods = modules(root, packages)
    lines = {m: len(p.read_text().splitlines()) for m, p in mods.items()}
    folders = Counter(str(p.parent.relative_to(root)) for p in mods.values() if p.name != "__init__.py")
    g = graph(root, packages)
    return {
        "modules": sum(folders.values()),
        "lines": sum(lines.values()),
        "folders": dict(sorted(folders.items())),
        "largest": sorted(((str(mods[m].relative_to(root)), n) for m, n in lines.items()),
                          key=lambda x: -x[1])[:10],
        "packages": {k: sorted(v) for k, v in sorted(package_graph(g).items())},
        "packages_lazy": {k: sorted(v - set(package_graph(g).get(k, ())))
                          for k, v in sorted(package_graph(graph(root, packages, depth="any")).items())},
        "cycles": cycles(g),
        "cycles_any_depth": cycles(graph(root, packages, depth="any")),
    }


def markdown(r: dict) -> str:
    out = [f"{r['modules']} modules, {r['lines']} lines.", "", "| folder | modules |", "|---|---|"]
    out += [f"| `{k}/` | {v} |" for k, v in r["folders"].items()]
    out += ["", "| largest module | lines |", "|---|---|"] + [f"| `{k}` | {v} |" for k, v in r["largest"]]
    out += ["", "| package | imports at module level | and only inside functions |", "|---|---|---|"]
    def names(pkgs: list[str]) -> str:
        return ", ".join(f"`{d}`" for d in pkgs) or "—"

    for k, v in r["packages"].items():
        out.append(f"| `{k}` | {names(v)} | {names(r['packages_lazy'].get(k, []))} |")
    out.append("")
    for title, key in (("Module-level import cycles", "cycles"),
                       ("Cycles counting imports inside functions", "cycles_any_depth")):
        out.append(f"{title}: " + ("; ".join(" ↔ ".join(c) for c in r[key]) or "none") + ".")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=ROOT)
    p.add_argument("--packages", default=",".join(SOURCE_PACKAGES))
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    packages = [x for x in a.packages.split(",") if (a.root / x).is_dir()]
    r = report(a.root, packages)
    print(markdown(r))
    if a.json:
        a.json.write_text(json.dumps(r, indent=2) + "\n")


if __name__ == "__main__":
    main()
