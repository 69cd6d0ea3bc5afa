#!/usr/bin/env python3
"""The import graph of a crate's top-level modules (`crate::X` paths in code that is not a
comment, a string or a test), its cycles, and exit status 1 if there is one:

    scripts/module_graph.py [learner] [--table]

A top-level module is `src/X.rs` or `src/X/**.rs` (its children, whose `super::` stays
inside it). Prints one line per cycle (Tarjan's strongly connected components); `--table`
prints every edge with its first site too.
"""
import os, re, sys, glob
from collections import defaultdict

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
IDENT = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')

def mask(src):
    """Blank comments (line, nested block, doc) and the contents of string/char literals.
    Newlines and the delimiting quotes are kept so offsets and line numbers stay valid."""
    out = list(src)
    n = len(src)
    i = 0

    def blank(a, b):
        for k in range(a, b):
            if out[k] != '\n':
                out[k] = ' '

    while i < n:
        c = src[i]
        prev = src[i - 1] if i > 0 else ' '
        if c == '/' and i + 1 < n and src[i + 1] == '/':
            j = src.find('\n', i)
            j = n if j < 0 else j
            blank(i, j); i = j; continue
        if c == '/' and i + 1 < n and src[i + 1] == '*':
            depth, j = 1, i + 2
            while j < n and depth:
                if src.startswith('/*', j): depth += 1; j += 2
                elif src.startswith('*/', j): depth -= 1; j += 2
                else: j += 1
            blank(i, j); i = j; continue
        # raw strings r"..", r#".."#, br#..#, cr#..#
        m = re.match(r'(?:b|c)?r(#*)"', src[i:i + 300]) if (c in 'bcr' and not (prev.isalnum() or prev == '_')) else None
        if m:
            hashes = m.group(1)
            start = i + m.end()
            end = src.find('"' + hashes, start)
            end = n if end < 0 else end
            blank(start, end); i = end + 1 + len(hashes); continue
        if c == '"' or (c in 'bc' and i + 1 < n and src[i + 1] == '"' and not (prev.isalnum() or prev == '_')):
            j = i + (1 if c == '"' else 2)
            start = j
            while j < n and src[j] != '"':
                j += 2 if src[j] == '\\' else 1
            blank(start, j); i = j + 1; continue
        if c == "'" or (c == 'b' and i + 1 < n and src[i + 1] == "'" and not (prev.isalnum() or prev == '_')):
            k = i if c == "'" else i + 1
            if k + 1 < n and src[k + 1] == '\\':
                j = k + 2
                while j < n and src[j] != "'":
                    j += 1
                blank(k + 1, j); i = j + 1; continue
            if k + 2 < n and src[k + 2] == "'":
                blank(k + 1, k + 2); i = k + 3; continue
            i = k + 1; continue  # lifetime / label
        i += 1
    return ''.join(out)


def match_close(code, open_idx):
    """Index of the brace/paren closing the one at open_idx (code must be masked)."""
    pairs = {'{': '}', '(': ')', '[': ']'}
    o = code[open_idx]; cl = pairs[o]; d = 0
    for k in range(open_idx, len(code)):
        if code[k] == o: d += 1
        elif code[k] == cl:
            d -= 1
            if d == 0: return k
    return len(code) - 1


def item_end(code, start):
    """From start (after attributes), the end of the item: its brace-matched block or ';'."""
    pd = 0
    for k in range(start, len(code)):
        ch = code[k]
        if ch in '([': pd += 1
        elif ch in ')]': pd -= 1
        elif ch == ';' and pd == 0: return k
        elif ch == '{' and pd == 0: return match_close(code, k)
    return len(code) - 1


ATTR = re.compile(r'#\s*\[')


def test_ranges(code):
    """Ranges of items carrying #[cfg(test)] or #[test] (any item: mod, fn, use, impl)."""
    rngs = []
    for m in re.finditer(r'#\s*\[\s*(cfg\s*\(\s*test\s*\)|test)\s*\]', code):
        k = m.end()
        while True:  # skip further attributes
            mm = re.compile(r'\s*#\s*\[').match(code, k)
            if not mm: break
            k = match_close(code, mm.end() - 1) + 1
        rngs.append((m.start(), item_end(code, k)))
    return rngs


def in_ranges(p, rngs):
    return any(a <= p <= b for a, b in rngs)


def lineno(code, p):
    return code.count('\n', 0, p) + 1


def split_top(s):
    parts, d, cur = [], 0, ''
    for ch in s:
        if ch in '<([': d += 1
        elif ch in '>)]': d -= 1
        if ch == ',' and d == 0: parts.append(cur.strip()); cur = ''
        else: cur += ch
    if cur.strip(): parts.append(cur.strip())
    return parts


def load(f):
    code = mask(open(f, encoding='utf-8').read())
    return None, code, test_ranges(code)


def graph(crate):
    lsrc = os.path.join(ROOT, crate, 'src')
    mods = [l.split()[-1].rstrip(';') for l in open(os.path.join(lsrc, 'lib.rs')) if re.match(r'\s*pub\s+mod\s', l)]
    files = {m: sorted(glob.glob(os.path.join(lsrc, m + '.rs')) +
                       glob.glob(os.path.join(lsrc, m, '**', '*.rs'), recursive=True)) for m in mods}
    edges = defaultdict(lambda: defaultdict(list))  # X -> Y -> [file:line]
    other = []
    for x, fl in files.items():
        for f in fl:
            _, code, tr = load(f)
            for m in re.finditer(r'(?<![\w$])crate\s*::\s*', code):
                if in_ranges(m.start(), tr): continue
                rest = code[m.end():]
                if rest.startswith('{'):
                    grp = code[m.end() + 1:match_close(code, m.end())]
                    targets = [IDENT.match(p).group(0) for p in split_top(grp) if IDENT.match(p)]
                else:
                    mi = IDENT.match(rest); targets = [mi.group(0)] if mi else []
                for y in targets:
                    where = '%s:%d' % (os.path.relpath(f, ROOT), lineno(code, m.start()))
                    if y in files:
                        if y != x: edges[x][y].append(where)
                    else:
                        other.append((x, y, where))
    return mods, edges, other


def tarjan(nodes, adj):
    index, low, on, st, out, c = {}, {}, set(), [], [], [0]
    sys.setrecursionlimit(10000)

    def sc(v):
        index[v] = low[v] = c[0]; c[0] += 1; st.append(v); on.add(v)
        for w in sorted(adj.get(v, ())):
            if w not in index: sc(w); low[v] = min(low[v], low[w])
            elif w in on: low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = st.pop(); on.discard(w); comp.append(w)
                if w == v: break
            out.append(sorted(comp))
    for v in sorted(nodes):
        if v not in index: sc(v)
    return out



def main():
    args = [a for a in sys.argv[1:] if not a.startswith('--')]
    crate = args[0] if args else 'learner'
    mods, edges, _ = graph(crate)
    adj = {x: set(ys) for x, ys in edges.items()}
    print('%s/src: %d top-level modules, %d edges' % (crate, len(mods), sum(len(v) for v in adj.values())))
    if '--table' in sys.argv:
        for x in sorted(mods):
            ys = edges.get(x, {})
            print('  %-12s -> %s' % (x, ', '.join('%s (%s)' % (y, ys[y][0].replace(crate + '/src/', '')) for y in sorted(ys)) or '-'))
    sccs = [c for c in tarjan(mods, adj) if len(c) > 1]
    for c in sccs:
        print('cycle: ' + ', '.join(c))
    print('%d cycles' % len(sccs))
    sys.exit(1 if sccs else 0)


if __name__ == '__main__':
    main()
