"""Scratch: is a block's yaw (mod a quarter turn) in the pixels around it? Random sim scenes
(World.randomize), each table block's centre projected into the image, a patch of the same
physical extent cut at each resolution, a small CNN trained on 12k patches to read the yaw.
The static camera rendered at 96 px (as the bags) read at 96 and area-downsampled to 64 (the
generator's and the policy's size), and rendered at 192 (the check that the probe learns where the
information is). (The wrist camera at the start pose does not see the desk's blocks: they lie
above its image's top edge.) Usage: patch_probe.py N_TRAIN N_TEST STEPS."""
import json, math, sys, time
from pathlib import Path
import numpy as np, torch, pybullet as pb
from torch import nn
from taksie_common.scene_state import BLOCKS
from taksie_sim_bridge.world import World, CameraSpec
from taksie_demos.skills.scene import where
from taksie_learning.images import resize_frames

torch.set_num_threads(2)
OUT = Path(__file__).parent


def project(view, proj, p):
    V = np.asarray(view).reshape(4, 4).T; P = np.asarray(proj).reshape(4, 4).T
    c = P @ V @ np.r_[p, 1.0]
    ndc = c[:3] / c[3]
    return (ndc[0] + 1) / 2, (1 - ndc[1]) / 2, c[3] > 0  # u right, v down, in [0, 1]


def render(n, seed0):
    w = World(camera=CameraSpec(width=96, height=96), wrist_camera=None)
    big = pb.computeProjectionMatrixFOV(w.camera.fov_deg, 1.0, w.camera.near, w.camera.far)
    rows = []
    for s in range(seed0, seed0 + n):
        st = w.randomize(s)
        ims = {'static96': w.render(), 'static192': w._render(192, 192, w._view, big)}
        for k, name in enumerate(BLOCKS):
            b = st.blocks[name]
            if where(b) != 'table':
                continue
            rows.append(dict(ims=ims, k=k, yaw=b.yaw, uv=project(w._view, w._proj, b.pos)))
    w.close()
    return rows


def patches(rows, size, extent):
    """(N, 3, p, p) patches of `extent` (fraction of the image width) around each block."""
    src = 'static96' if size <= 96 else 'static192'
    p = max(4, int(round(extent * size)))
    scenes = {id(r['ims']): r['ims'][src] for r in rows}  # a scene's blocks share its frame
    resized = dict(zip(scenes, resize_frames(np.stack(list(scenes.values())), size)))
    out, keep = [], []
    for i, r in enumerate(rows):
        u, v, front = r['uv']
        im = resized[id(r['ims'])]
        cx, cy = int(round(u * size)), int(round(v * size))
        x0, y0 = cx - p // 2, cy - p // 2
        if not front or x0 < 0 or y0 < 0 or x0 + p > size or y0 + p > size:
            continue
        out.append(im[y0:y0 + p, x0:x0 + p]); keep.append(i)
    x = torch.as_tensor(np.stack(out)).permute(0, 3, 1, 2).float() / 255
    return x, keep


class Net(nn.Module):
    def __init__(self):
        super().__init__()
        self.up = nn.Upsample(size=(32, 32), mode='bilinear', align_corners=False)
        layers, c = [], 3
        for k in (32, 64, 128):
            layers += [nn.Conv2d(c, k, 3, 1, 1), nn.GroupNorm(8, k), nn.SiLU(), nn.MaxPool2d(2)]
            c = k
        self.conv = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(c * 16 + 3, 256), nn.SiLU(), nn.Linear(256, 2))

    def forward(self, x, k):
        h = self.conv(self.up(x)).flatten(1)
        return self.head(torch.cat([h, nn.functional.one_hot(k, 3).float()], 1))


def err(pred, yaw):
    d = torch.atan2(pred[:, 1], pred[:, 0]) - 4 * yaw
    return torch.atan2(torch.sin(d), torch.cos(d)).abs() / 4


def run(train, test, size, extent, steps=2000, seed=0):
    torch.manual_seed(seed)
    xa, ka_ = patches(train, size, extent); xb, kb_ = patches(test, size, extent)
    ka = torch.tensor([train[i]['k'] for i in ka_]); ya = torch.tensor([train[i]['yaw'] for i in ka_]).float()
    kb = torch.tensor([test[i]['k'] for i in kb_]); yb = torch.tensor([test[i]['yaw'] for i in kb_]).float()
    net = Net(); opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 2e-3, total_steps=steps)
    g = torch.Generator().manual_seed(seed)
    for step in range(steps):
        j = torch.randint(len(ka), (128,), generator=g)
        out = net(xa[j], ka[j])
        loss = (out - torch.stack([torch.cos(4 * ya[j]), torch.sin(4 * ya[j])], 1)).pow(2).mean()
        opt.zero_grad(); loss.backward(); opt.step(); sched.step()
    net.eval()
    with torch.no_grad():
        e = err(net(xb, kb), yb)
    return dict(view='static', size=size, patch_px=int(xa.shape[-1]), train=len(ka), test=len(kb),
                median_rad=round(float(e.median()), 4), mean_rad=round(float(e.mean()), 4),
                within_0p1=round(float((e < 0.1).float().mean()), 3), chance_median_rad=round(math.pi / 8, 4))


if __name__ == '__main__':
    n_train, n_test, steps = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    t0 = time.time()
    train, test = render(n_train, 100000), render(n_test, 900000)
    print('rendered', len(train), len(test), f'{time.time() - t0:.0f}s', flush=True)
    res = []
    for size in (192, 96, 64):
        t0 = time.time()
        r = run(train, test, size, 0.16, steps)
        r['seconds'] = round(time.time() - t0)
        print(json.dumps(r), flush=True); res.append(r)
        (OUT / 'patch_result.json').write_text(json.dumps(res, indent=1))
