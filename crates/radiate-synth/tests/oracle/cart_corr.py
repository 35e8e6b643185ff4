#!/usr/bin/env python3
"""Known answer of `radar.cart_corr_radial` / `radar.cart_corr_tangential` on the vendored fixture
for crates/radiate-synth/tests/realism.rs, computed with numpy independently of the Rust code.

Usage: python3 cart_corr.py crates/radiate-io/tests/fixtures/tiny_foggy/Navtech_Cartesian/*.png
Prints: radial 0.6615 229329 / tangential 0.5695 228286 (coefficient, pairs)."""
# Independent numpy computation of radar.cart_corr_radial / _tangential (radfuse synth-report):
# pixels 15-45 m from the sensor (pixel centres, sensor at (576, 576)), within 20 degrees of an
# image axis, grey < 70; grey minus the mean of the 15x15 window around it (clipped at the borders);
# Pearson correlation pooled over all pairs with the pixel one further along the axis (col + 1 in
# the left/right sectors, row + 1 ahead/behind) and two across it (row + 2 / col + 2), where that
# pixel is also < 70.
import sys, glob, numpy as np
from PIL import Image
tot={0:[],1:[]}
for f in sys.argv[1:]:
    v=np.asarray(Image.open(f).convert('L')).astype(np.float64); h,w=v.shape
    ii=np.zeros((h+1,w+1)); ii[1:,1:]=v.cumsum(0).cumsum(1)
    r=np.arange(h)[:,None]; c=np.arange(w)[None,:]
    r0=np.clip(r-7,0,h); r1=np.clip(r+8,0,h); c0=np.clip(c-7,0,w); c1=np.clip(c+8,0,w)
    s=ii[r1,c1]-ii[r0,c1]-ii[r1,c0]+ii[r0,c0]
    hp=v-s/((r1-r0)*(c1-c0))
    dx=c+0.5-w/2; dy=r+0.5-h/2; rad=np.hypot(dx,dy); t=np.tan(np.radians(20))
    ok=(rad>=15/0.173611)&(rad<45/0.173611)&(v<70)
    ok[h-2:,:]=False; ok[:,w-2:]=False
    side=ok&(np.abs(dy)<=np.abs(dx)*t); updown=ok&~side&(np.abs(dx)<=np.abs(dy)*t)
    def pairs(mask,d_r,d_c):
        rr,cc=np.nonzero(mask); q=v[rr+d_r,cc+d_c]<70
        return hp[rr[q],cc[q]], hp[rr[q]+d_r,cc[q]+d_c]
    for k,(a,b) in enumerate([((0,1),(1,0)),((2,0),(0,2))]):
        x1,y1=pairs(side,*a); x2,y2=pairs(updown,*b)
        tot[k].append((np.concatenate([x1,x2]),np.concatenate([y1,y2])))
for k,name in ((0,'radial'),(1,'tangential')):
    x=np.concatenate([p[0] for p in tot[k]]); y=np.concatenate([p[1] for p in tot[k]])
    print(name, '%.4f'%np.corrcoef(x,y)[0,1], len(x))
