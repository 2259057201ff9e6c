# Token values of each last-block attention overlay in a chi inspect recording: the peak token and
# the value (relative to the peak) at tokens given on the command line.
# Usage: peaks.py RECORDING.rrd [--patch PX] [ROW,COL ...]   (PX: the model's token size, default 8)
import argparse, re, numpy as np, rerun.experimental as e
ap = argparse.ArgumentParser()
ap.add_argument('recording'); ap.add_argument('probes', nargs='*'); ap.add_argument('--patch', type=int, default=8)
args = ap.parse_args()
probes, s = [tuple(map(int, t.split(','))) for t in args.probes], args.patch
maps = {}
for ch in e.RrdReader(args.recording).stream():
    p = str(ch.entity_path)
    block = re.search(r'/attention/[^/]+/dcr(\d+)/', p + '/')
    if block is None: continue
    rb = ch.to_record_batch()
    f = rb.column('Image:format')[0][0].as_py()
    w, h = f['width'], f['height']
    alpha = np.asarray(rb.column('Image:buffer')[0][0].values, dtype=np.float32).reshape(h, w, 4)[..., 3]
    # the overlay is the map upsampled bilinearly; its value at a token centre is the token's
    maps[p] = (int(block.group(1)), alpha.reshape(h // s, s, w // s, s)[:, s // 2 - 1:s // 2 + 1, :, s // 2 - 1:s // 2 + 1].mean(axis=(1, 3)))
last = max(b for b, _ in maps.values())
for p, (b, t) in sorted(maps.items()):
    if b != last: continue
    r, c = np.unravel_index(np.argmax(t), t.shape)
    extra = ' '.join(f"({pr},{pc})={t[pr, pc] / t[r, c]:.2f}" for pr, pc in probes)
    print(f"{p.split('attention/')[1]:28s} peak ({r},{c}) {extra}")
