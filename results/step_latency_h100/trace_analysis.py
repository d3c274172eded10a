# Reads the trace that benchmarks/step_latency.py --trace-envs 64 --trace-calls 3 recorded on the H100 (trace_step.xplane.pb, 10.9 MB,
# not kept here) and splits each traced call into GPU busy time, gaps, and the gaps after the device-to-host copies
# (the while loop's host round trips). Output: trace_analysis.json. Run with the jax of the venv (0.10.2 read it).
import json, collections, re, numpy as np
from jax.profiler import ProfileData
d = ProfileData.from_file('trace_step.xplane.pb')
gpu = d.find_plane_with_name('/device:GPU:0'); host = d.find_plane_with_name('/host:CPU')
calls = []
for line in host.lines:
    for ev in line.events:
        if ev.name.startswith('dclaw_step_'): calls.append((ev.start_ns, ev.end_ns, ev.name))
calls.sort(); print('calls', [(c[2], (c[1]-c[0])/1e6) for c in calls])
evs = sorted([(e.start_ns, e.end_ns, e.name) for l in gpu.lines for e in l.events])
out = {}
for s0, s1, nm in calls:
    ce = [e for e in evs if e[0] >= s0 and e[1] <= s1]
    st = np.array([e[0] for e in ce]); en = np.array([e[1] for e in ce]); dur = en - st
    gaps = st[1:] - en[:-1]
    d2h = [i for i, e in enumerate(ce) if 'MemcpyD2H' in e[2] or 'DtoH' in e[2]]
    # gap after each D2H copy = host round trip
    rt = [gaps[i] for i in d2h if i < len(gaps)]
    r = {'wall_ms': (s1-s0)/1e6, 'gpu_events': len(ce), 'busy_ms': dur.sum()/1e6, 'first_to_last_ms': (en.max()-st.min())/1e6,
         'gap_ms': gaps[gaps>0].sum()/1e6, 'median_event_us': float(np.median(dur))/1e3, 'median_gap_us': float(np.median(gaps))/1e3,
         'gaps_over_10us': int((gaps>10000).sum()), 'gap_over_10us_ms': gaps[gaps>10000].sum()/1e6,
         'd2h': len(d2h), 'gap_after_d2h_ms': float(np.sum(rt))/1e6, 'median_gap_after_d2h_us': float(np.median(rt))/1e3 if rt else None}
    print(nm, json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}))
    out[nm] = r
# busy by kernel group (last call)
s0, s1, _ = calls[-1]
ce = [e for e in evs if e[0] >= s0 and e[1] <= s1]
grp = collections.defaultdict(lambda: [0, 0])
for a, b, nm in ce:
    k = re.sub(r'[._]\d+$', '', nm)[:60]
    grp[k][0] += 1; grp[k][1] += b - a
top = sorted(grp.items(), key=lambda kv: -kv[1][1])[:15]
for k, (n, t) in top: print(f'{t/1e6:7.3f} ms {n:6d} x  {k}')
json.dump({'per_call': out, 'top_by_time_last_call': [(k, n, t/1e6) for k, (n, t) in top]}, open('/tmp/ana.json', 'w'), indent=1)
