# Token values of each last-block attention overlay in a chi inspect recording: the peak token and
# the value (relative to the peak) at tokens given on the command line.
# Usage: peaks.py RECORDING.rrd [ROW,COL ...]
import sys, numpy as np, rerun.experimental as e
path, probes = sys.argv[1], [tuple(map(int, t.split(','))) for t in sys.argv[2:]]
for ch in e.RrdReader(path).stream():
    p = str(ch.entity_path)
    if '/attention/' not in p or 'dcr1' not in p: continue
    rb = ch.to_record_batch()
    buf = np.asarray(rb.column('Image:buffer')[0][0].values, dtype=np.float32)
    f = rb.column('Image:format')[0][0].as_py()
    w, h = f['width'], f['height']
    a = buf.reshape(h, w, 4)[..., 3]
    t = a.reshape(h//8, 8, w//8, 8)[:, 3:5, :, 3:5].mean(axis=(1, 3))  # token centres
    r, c = np.unravel_index(np.argmax(t), t.shape)
    extra = ' '.join(f"({pr},{pc})={t[pr,pc]/t[r,c]:.2f}" for pr, pc in probes)
    print(f"{p.split('attention/')[1]:28s} peak ({r},{c}) {extra}")
