#!/usr/bin/env python3
"""Module cycles per crate: edges from `crate::a::b` (and `super::`) references in each
module file, test modules left out."""
import re, os, sys, glob
def modname(root, path):
    rel = os.path.relpath(path, root)[:-3]
    parts = rel.split(os.sep)
    if parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return "::".join(parts)
bad = 0
for src in sorted(glob.glob("crates/*/src") + ["app/src"]):
    files = [f for f in glob.glob(src + "/**/*.rs", recursive=True) if not re.search(r"(^|/)tests?(\.rs|/)|_tests\.rs$", os.path.relpath(f, src))]
    mods = {modname(src, f): f for f in files}
    graph = {m: set() for m in mods}
    # names the crate root re-exports (`pub use module::{A, B}`): where they live
    root = [f for f in files if modname(src, f) == ""]
    reexport = {}
    if root:
        rt = open(root[0]).read()
        for mod_, names in re.findall(r"pub use ([a-z_][a-z0-9_:]*)::\{([^}]*)\}", rt):
            for n in re.split(r"[,\s]+", names):
                if n: reexport[n] = mod_.split("::")[0]
        for mod_, n in re.findall(r"pub use ([a-z_][a-z0-9_:]*)::([A-Za-z_][A-Za-z0-9_]*);", rt):
            reexport[n] = mod_.split("::")[0]
    for m, f in mods.items():
        text = open(f).read()
        cut = re.search(r"#\[cfg\(test\)\]\s*mod tests\s*\{", text)
        if cut: text = text[:cut.start()]
        text = re.sub(r"//.*", "", text)
        refs = re.findall(r"crate::((?:[a-z_][a-z0-9_]*::)*[A-Za-z_][A-Za-z0-9_]*)", text)
        for group in re.findall(r"crate::\{([^}]*)\}", text):
            refs += [n.strip() for n in group.split(",") if n.strip()]
        refs = [reexport.get(r, r) if "::" not in r else r for r in refs]
        for ref in refs:
            parts = ref.split("::")
            # longest module prefix
            for k in range(len(parts), 0, -1):
                cand = "::".join(parts[:k])
                if cand in mods and cand != m and not m.startswith(cand + "::") and cand != "":
                    graph[m].add(cand); break
        for ref in re.findall(r"\bsuper::([a-z_][a-z0-9_]*)", text):
            parent = m.rsplit("::", 1)[0] if "::" in m else ""
            cand = (parent + "::" + ref) if parent else ref
            if cand in mods and cand != m: graph[m].add(cand)
    # cycles: SCCs
    index, low, stack, on, sccs, i = {}, {}, [], set(), [], [0]
    def strong(v):
        index[v] = low[v] = i[0]; i[0] += 1; stack.append(v); on.add(v)
        for w in graph[v]:
            if w not in index: strong(w); low[v] = min(low[v], low[w])
            elif w in on: low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            c = []
            while True:
                w = stack.pop(); on.discard(w); c.append(w)
                if w == v: break
            if len(c) > 1: sccs.append(c)
    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index: strong(v)
    for c in sccs:
        bad += 1
        print(f"{src}: cycle among {sorted(c)}")
        for a in c:
            print("   ", a, "->", sorted(graph[a] & set(c)))
print("cycles:", bad)
