#!/usr/bin/env python3
"""Functions longer than a limit (default 120 lines) in the crates and the app, test
modules left out: `python3 scripts/fn_lengths.py [LIMIT]`, longest first."""
import re,glob,sys
limit=int(sys.argv[1]) if len(sys.argv)>1 else 120
out=[]
for f in glob.glob('crates/*/src/**/*.rs',recursive=True)+glob.glob('app/src/**/*.rs',recursive=True):
    lines=open(f).read().split('\n')
    i=0
    while i<len(lines):
        m=re.match(r'\s*(pub(\([a-z]+\))?\s+)?(const\s+)?(async\s+)?fn\s+([a-z_0-9]+)',lines[i])
        if m:
            depth=0; started=False; j=i
            while j<len(lines):
                l=re.sub(r'"(\\.|[^"\\])*"','""',lines[j])
                l=re.sub(r"'.'","''",l)
                l=l.split('//')[0]
                if not started and ';' in l and '{' not in l: break
                depth+=l.count('{')-l.count('}')
                if '{' in l: started=True
                if started and depth<=0: break
                j+=1
            n=j-i+1
            if n>limit and 'tests' not in f: out.append((n,f,i+1,m.group(5)))
            i+=1
        else: i+=1
for o in sorted(out,reverse=True): print(*o)
