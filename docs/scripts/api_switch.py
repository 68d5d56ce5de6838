"""One-off rewrite (issue 25): the flat alias names (jgran.solve, jgran.sweep, ...) -> the public API
(`from jgran import simulate`) where every imported name is public, else the layer's real module path
(`from jgran.integrate.solve import plan`). Run from the repository root: `python docs/scripts/api_switch.py`.

Kept in the repository as the record of how the names were changed (CHANGELOG.md lists them).
"""

import json
import re
import subprocess
import sys

LAYOUT = {
    "core": ("grid", "state", "params", "laws", "boundaries", "model", "upwind", "spectral"),
    "integrate": ("stepper", "timestep", "solve", "checkpoint"),
    "analysis": ("diagnostics", "floquet"),
    "theory": ("stability", "appendix_b", "fixed_bed"),
    "files": ("io",),
    "plots": ("plot", "movie", "regime_map"),
    "apps": ("sweep", "fit", "reproduce", "studies"),
}
REAL = {m: f"{sub}.{m}" for sub, mods in LAYOUT.items() for m in mods}
MODULES = {"diagnostics", "floquet", "io"}  # public names of jgran that are these modules themselves
RENAMED = {("sweep", "continuation"): "sweep_continuation"}  # jgran.continuation is the new continuation package


def public_names():
    sys.path.insert(0, ".")
    import jgran

    return set(jgran.__all__)


def rewrite(text: str, public: set, prose: bool) -> str:
    alias = "|".join(REAL)

    def from_import(m):
        mod, names = m.group(1), m.group(2)
        listed = [n.strip().split(" as ")[0].strip() for n in names.strip("()\n ").replace("\n", " ").split(",") if n.strip()]
        listed = [n for n in listed if n and not n.startswith("#")]
        public_listed = [RENAMED.get((mod, n), n) for n in listed]
        if listed and all(n in public for n in public_listed) and "#" not in names:
            for (rmod, old), new in RENAMED.items():
                if mod == rmod:
                    names = re.sub(rf"\b{old}\b(?! as)", f"{new} as {old}", names)
            return f"from jgran import {names}"
        return f"from jgran.{REAL[mod]} import {names}"

    # from jgran import M (an alias module): from its layer, unless jgran's name is that module itself
    def from_top(m):
        indent, items = m.group(1), [x.strip() for x in m.group(2).split(",")]
        keep = [it for it in items if it.split(" as ")[0].strip() not in REAL or it.split(" as ")[0].strip() in MODULES]
        moved = [it for it in items if it not in keep]
        if not moved:
            return m.group(0)
        lines = [f"{indent}from jgran import {', '.join(keep)}"] if keep else []
        lines += [f"{indent}from jgran.{REAL[it.split(' as ')[0].strip()].split('.')[0]} import {it}" for it in moved]
        return "\n".join(lines)

    text = re.sub(r"(?m)^([ \t]*)from jgran import ([^\n(#\\]+?)[ \t]*$", from_top, text)

    # from jgran.M import a, b   |   from jgran.M import (\n a,\n b\n)
    text = re.sub(rf"from jgran\.({alias}) import (\([^)]*\)|[^\n]*)", from_import, text)
    # import jgran.M as X
    text = re.sub(rf"import jgran\.({alias})\b", lambda m: f"import jgran.{REAL[m.group(1)]}", text)

    # jgran.M.name: the public name in prose, the real module everywhere else (monkeypatch targets);
    # a bare jgran.M: the real module (one pass, so that a rewritten name is not rewritten again)
    def dotted(m):
        mod, name = m.group(1), m.group(2)
        if name is None:
            return f"jgran.{REAL[mod]}"
        name = RENAMED.get((mod, name), name)
        if prose and name in public:
            return f"jgran.{name}"
        return f"jgran.{REAL[mod]}.{name}"

    text = re.sub(rf"(?<![\w.])jgran\.({alias})(?:\.([A-Za-z_]\w*)|\b(?![\w.(]))", dotted, text)
    return text


def main():
    public = public_names()
    files = subprocess.run(["git", "ls-files"], capture_output=True, text=True, check=True).stdout.split()
    changed = []
    for path in files:
        if not path.endswith((".py", ".md", ".ipynb")) or path in ("docs/scripts/api_switch.py", "CHANGELOG.md"):
            continue
        if path.startswith("docs/api/") or path in ("docs/index.md", "docs/getting-started.md"):
            continue  # the site's own pages, written for the public API already
        if path == "jgran/__init__.py":
            continue
        old = open(path, encoding="utf-8").read()
        if path.endswith(".ipynb"):  # cell by cell: the sources are JSON strings
            nb = json.loads(old)
            for cell in nb["cells"]:
                src = "".join(cell["source"])
                cell["source"] = rewrite(src, public, prose=True).splitlines(keepends=True)
            new = json.dumps(nb, indent=1, ensure_ascii=False) + "\n"
            if json.loads(new) == json.loads(old):
                continue
        else:
            new = rewrite(old, public, prose=path.endswith(".md") and not path.startswith("jgran/"))
        if new != old:
            open(path, "w", encoding="utf-8").write(new)
            changed.append(path)
    print(f"{len(changed)} files rewritten")


if __name__ == "__main__":
    main()
