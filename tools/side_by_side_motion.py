#!/usr/bin/env python3
"""The docs' side-by-side of one held-out view of the generated moving scene
(BENCHMARKS.md, "Subjects that move"): the static model's render, nerfies'
render and the ground truth of the same validation-camera view (the same
instant), each enlarged with nearest-neighbour. Needs Pillow.

usage: side_by_side_motion.py SCENE VIEW STATIC_EVAL NERFIES_EVAL OUT.png
  SCENE: the generated scene (its test/ images); VIEW: the view's index in
  the test split (the eval folders' NNN.png). The labels say what each is.
"""
import json
import sys
from PIL import Image, ImageDraw

scene, idx, static_dir, nerfies_dir, out = sys.argv[1:6]
idx = int(idx)
frames = json.load(open(f'{scene}/transforms_test.json'))['frames']
truth_path = f"{scene}/{frames[idx]['file_path']}"
if not truth_path.endswith('.png'):
    truth_path += '.png'
im = Image.open(truth_path).convert('RGBA')
w = Image.new('RGBA', im.size, (255, 255, 255, 255))
w.alpha_composite(im)
truth = w.convert('RGB')
static = Image.open(f'{static_dir}/{idx:03}.png').convert('RGB')
nerfies = Image.open(f'{nerfies_dir}/{idx:03}.png').convert('RGB')
S = max(1, 256 // truth.size[0])
big = lambda p: p.resize((p.size[0] * S, p.size[1] * S), Image.NEAREST)
t = frames[idx].get('time')
when = f' (t = {t:.2f})' if t is not None else ''
panels = [(big(static), 'instant_ngp (static)'), (big(nerfies), 'nerfies'),
          (big(truth), 'ground truth' + when)]
H = max(p.size[1] for p, _ in panels)
W = sum(p.size[0] for p, _ in panels) + 10 * (len(panels) + 1)
canvas = Image.new('RGB', (W, H + 34), (255, 255, 255))
d = ImageDraw.Draw(canvas)
x = 10
for p, label in panels:
    canvas.paste(p, (x, 10))
    d.text((x, H + 16), label, fill=(0, 0, 0))
    x += p.size[0] + 10
canvas.save(out)
