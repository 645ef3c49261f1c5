#!/usr/bin/env python3
"""The docs' side-by-side of one lego val view at 1/8 scale (BENCHMARKS.md,
"Anti-aliasing across scales"): the ground truth at 200x200 and at 1/8
(box-filtered on white), and two models' 1/8 renders from `vknerf eval
--multiscale`, each enlarged 8x with nearest-neighbour. Needs Pillow.

usage: side_by_side_multiscale.py LEGO VAL_INDEX VIEW PLAIN_EVAL MIP_EVAL OUT.png
  VAL_INDEX: the val image r_N.png; VIEW: its index in the eval's views
  (NNN.png) at 1/8 scale.
"""
import sys
from PIL import Image, ImageDraw

lego, vi, idx, plain_dir, mip_dir, out = sys.argv[1:7]
im = Image.open(f'{lego}/val/r_{vi}.png').convert('RGBA')
w = Image.new('RGBA', im.size, (255, 255, 255, 255))
w.alpha_composite(im)
rgb = w.convert('RGB')
truth = rgb.reduce(32)
plain = Image.open(f'{plain_dir}/{int(idx):03}.png').convert('RGB')
mip = Image.open(f'{mip_dir}/{int(idx):03}.png').convert('RGB')
S = 8
big = lambda p: p.resize((p.size[0] * S, p.size[1] * S), Image.NEAREST)
panels = [(rgb.reduce(4), 'truth 200x200'), (big(truth), 'truth: 1/8 (25x25), x8'),
          (big(plain), 'instant_ngp: 1/8, x8'), (big(mip), 'instant_ngp_mip: 1/8, x8')]
W = sum(p.size[0] for p, _ in panels) + 10 * (len(panels) + 1)
canvas = Image.new('RGB', (W, 240), (255, 255, 255))
d = ImageDraw.Draw(canvas)
x = 10
for p, label in panels:
    canvas.paste(p, (x, 10))
    d.text((x, 218), label, fill=(0, 0, 0))
    x += p.size[0] + 10
canvas.save(out)
