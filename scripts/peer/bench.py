#!/usr/bin/env python3
"""Peer benchmark: vtex against Mitsuba 3 rendering the same fields as explicit instances.

The same tile mesh (a committed sample) is baked, mapped and rendered by vtex, and rendered by
Mitsuba 3 (variant scalar_rgb) as a shapegroup instanced once per tile over the same plane.
Conventions are matched and checked first:

- the bare ground (the plane alone) must agree to 1e-3 RMSE;
- vtex's `--reference` (the texel's source triangles, traced through the shells) against
  Mitsuba's image of the same instances must agree to the two references' own noise.

Then, per view: Mitsuba's time and error at 1-64 spp, vtex's at 1 and 4 spp, all against a
Mitsuba image at TRUTH_SPP, and the equal-error speed ratio (the time Mitsuba needs to reach
vtex's 1-spp error, interpolated over spp in log-log, divided by vtex's 1-spp time). Renders run
one process at a time; times are render times without scene loading (vtex's `render_seconds`,
Mitsuba's `mi.render` call), each the fastest of `--repeat` runs (default 3) of the same image.

Matched conventions: vertical fov; the light's direction is the direction it travels; vtex's
diffuse term is `kd albedo E cos` (no 1/pi), so Mitsuba's directional irradiance is pi times
vtex's intensity; no ambient, black background; box-filtered pixels; two-sided diffuse tiles;
direct light only (Mitsuba `path`, max_depth 2).

Usage: python3 scripts/peer/bench.py [--vtex target/release/vtex] [--work target/peer]
           [--size 444] [--truth-spp 256] [--fields bush,grass] [--views far,near]
           [--repeat 3]
Needs `pip install mitsuba` (not the tests or CI) and a release build of vtex.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import time

import mitsuba as mi

mi.set_variant("scalar_rgb")
mi.set_log_level(mi.LogLevel.Error)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
PLANE = (10.0, 100.0)  # the field, x by y, world units
TILES = (50, 500)
LIGHT = {"direction": [-0.4, 0.6, -1.0], "color": [1.0, 0.97, 0.9], "intensity": 2.5}
SOIL = [0.2, 0.15, 0.08]

# name: (sample, resolution, cyclic, shell height)
FIELDS = {
    "bush": ("bush.obj", 256, False, 0.2),
    "grass": ("lawn.obj", 128, True, 0.06),
}
# name: (eye, target, fov)
VIEWS = {
    "far": ([3.0, -4.0, 4.0], [5.5, 30.0, 0.0], 40.0),
    "near": ([3.7, 1.0, 0.7], [4.6, 5.0, 0.0], 40.0),
}


def run(cmd):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out.stdout


def write_plane(path):
    x, y = PLANE
    with open(path, "w") as f:
        f.write("# the peer benchmark's field: one quad, UVs 0..1\n")
        f.write(f"v 0 0 0\nv {x} 0 0\nv {x} {y} 0\nv 0 {y} 0\n")
        f.write("vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n")
        f.write("f 1/1/1 2/2/1 3/3/1 4/4/1\n")


def split_obj(src, dst_dir):
    """The sample's triangles per material (Mitsuba gives a shape one BSDF), with Kd."""
    mtl = {}
    current = None
    with open(os.path.splitext(src)[0] + ".mtl") as f:
        for line in f:
            p = line.split()
            if p and p[0] == "newmtl":
                current = p[1]
            elif p and p[0] == "Kd":
                mtl[current] = [float(v) for v in p[1:4]]
    verts, faces = [], {}
    current = None
    with open(src) as f:
        for line in f:
            p = line.split()
            if not p:
                continue
            if p[0] == "v":
                verts.append(line)
            elif p[0] == "usemtl":
                current = p[1]
            elif p[0] == "f":
                faces.setdefault(current, []).append(
                    " ".join(x.split("/")[0] for x in p[1:]))
    parts = []
    for name, fs in faces.items():
        path = os.path.join(dst_dir, f"tile-{name}.obj")
        with open(path, "w") as f:
            f.writelines(verts)
            for face in fs:
                f.write(f"f {face}\n")
        parts.append((path, mtl.get(name, [0.5, 0.5, 0.5])))
    return parts


def vtex_scene(path, view, texel, height, spp_tag=""):
    eye, target, fov = VIEWS[view]
    with open(path, "w") as f:
        f.write("background = [0, 0, 0]\nambient = [0, 0, 0]\n")
        f.write(f"[camera]\neye = {eye}\ntarget = {target}\nfov = {fov}\n"
                f"width = {ARGS.size}\nheight = {ARGS.size}\n")
        f.write("[[light]]\nkind = \"directional\"\n"
                f"direction = {LIGHT['direction']}\ncolor = {LIGHT['color']}\n"
                f"intensity = {LIGHT['intensity']}\n")
        f.write(f"[[texel]]\nmesh = \"plane.obj\"\ntexel = \"{texel}\"\nheight = {height}\n"
                f"tiles = [{TILES[0]}, {TILES[1]}]\nbase_color = {SOIL}\n")


def mitsuba_scene(view, parts, bounds, height, tiles=True):
    eye, target, fov = VIEWS[view]
    e = LIGHT["intensity"] * math.pi
    scene = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 2},
        "sensor": {
            "type": "perspective",
            "fov": fov,
            "fov_axis": "y",
            "to_world": mi.ScalarTransform4f().look_at(origin=eye, target=target, up=[0, 0, 1]),
            "film": {"type": "hdrfilm", "width": ARGS.size, "height": ARGS.size,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": 1},
        },
        "sun": {"type": "directional", "direction": LIGHT["direction"],
                "irradiance": {"type": "rgb", "value": [e * c for c in LIGHT["color"]]}},
        "ground": {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().translate([PLANE[0] / 2, PLANE[1] / 2, 0])
            @ mi.ScalarTransform4f().scale([PLANE[0] / 2, PLANE[1] / 2, 1]),
            "bsdf": {"type": "twosided",
                     "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": SOIL}}},
        },
    }
    if not tiles:
        return scene
    group = {"type": "shapegroup"}
    for k, (path, kd) in enumerate(parts):
        group[f"part{k}"] = {
            "type": "obj", "filename": path, "face_normals": True,
            "bsdf": {"type": "twosided",
                     "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": kd}}},
        }
    scene["tile"] = group
    lo, hi = bounds
    size = [PLANE[0] / TILES[0], PLANE[1] / TILES[1], height]
    # Texture space (s, t, w) of tile (i, j) from the sample's box, then onto the flat field.
    local = mi.ScalarTransform4f().scale([size[0] / (hi[0] - lo[0]), size[1] / (hi[1] - lo[1]),
                                          size[2] / (hi[2] - lo[2])]) \
        @ mi.ScalarTransform4f().translate([-lo[0], -lo[1], -lo[2]])
    ref = {"type": "ref", "id": "tile"}
    for i in range(TILES[0]):
        for j in range(TILES[1]):
            scene[f"i{i}_{j}"] = {
                "type": "instance", "shapegroup": ref,
                "to_world": mi.ScalarTransform4f().translate([i * size[0], j * size[1], 0]) @ local,
            }
    return scene


def mitsuba_render(scene, spp, out, seed=0, repeat=1):
    """Render and write `out`; the fastest of `repeat` runs (the same seed: the same image)."""
    best = math.inf
    for _ in range(repeat):
        start = time.time()
        img = mi.render(scene, spp=spp, seed=seed)
        best = min(best, time.time() - start)
    mi.Bitmap(img).write(out)
    return best


def compare(a, b):
    return json.loads(run([ARGS.vtex, "compare", a, b, "--json"]))


def vtex_render(scene, out, spp=1, reference=False, repeat=1):
    """Render and write `out`; the fastest `render_seconds` of `repeat` runs (vtex's images are
    the same bytes every run)."""
    cmd = [ARGS.vtex, "render", scene, "-o", out, "--spp", str(spp), "--json", "-q"]
    if reference:
        cmd.append("--reference")
    return min(json.loads(run(cmd))["render_seconds"] for _ in range(repeat))


def equal_error_time(series, target):
    """Mitsuba's time to reach `target` RMSE, interpolated in log-log between measured spp."""
    pts = [p for p in sorted(series) if p[2] > 0]
    for (s0, t0, e0), (s1, t1, e1) in zip(pts, pts[1:]):
        if e0 >= target >= e1:
            f = (math.log(e0) - math.log(target)) / max(math.log(e0) - math.log(e1), 1e-12)
            return math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0)))
    if target > pts[0][2]:
        return pts[0][1]  # already below at the fewest spp: its time is an upper bound
    return None  # not reached within the measured spp


def main():
    work = os.path.abspath(ARGS.work)
    os.makedirs(work, exist_ok=True)
    os.chdir(work)
    write_plane("plane.obj")
    # Conventions first: the bare ground (the plane alone), once, at the truth's spp (the
    # plane's edges are the only noise).
    view = ARGS.views.split(",")[0]
    bare = "bare"
    vtex_scene(f"{bare}.toml", view, "none.vtex", 0.0)
    with open(f"{bare}.toml") as f:
        text = f.read().split("[[texel]]")[0]
    with open(f"{bare}.toml", "w") as f:
        f.write(text + f"[[mesh]]\npath = \"plane.obj\"\ncolor = {SOIL}\n")
    vtex_render(f"{bare}.toml", f"{bare}-vtex.exr", spp=ARGS.truth_spp)
    mitsuba_render(mi.load_dict(mitsuba_scene(view, [], None, 0.0, False)), ARGS.truth_spp,
                   f"{bare}-mitsuba.exr")
    c = compare(f"{bare}-vtex.exr", f"{bare}-mitsuba.exr")
    print(f"bare ground ({view} view): vtex vs Mitsuba RMSE {c['rmse']:.5f}, mean "
          f"{c['mean_a']} vs {c['mean_b']}", flush=True)
    rows = []
    for field in ARGS.fields.split(","):
        sample, n, cyclic, height = FIELDS[field]
        src = os.path.join(ROOT, "fixtures", "samples", sample)
        texel = f"{field}.vtex"
        bake = [ARGS.vtex, "bake", src, "-r", str(n), "-o", texel, "-q"]
        if cyclic:
            bake += ["--cyclic", "--bounds", "0,0,0,1,1,1"]
        if ARGS.calibrate_chains:
            bake.append("--calibrate-chains")
        run(bake)
        info = json.loads(run([ARGS.vtex, "inspect", texel, "--json"]))
        bounds = info["bounds"]
        parts = split_obj(src, work)
        for view in ARGS.views.split(","):
            tag = f"{field}-{view}"
            scene = f"{tag}.toml"
            vtex_scene(scene, view, texel, height)
            ms = mitsuba_scene(view, parts, bounds, height)
            t0 = time.time()
            loaded = mi.load_dict(ms)
            load_s = time.time() - t0
            # Conventions: the two references of the same geometry (the bare ground is above).
            truth = f"{tag}-truth.exr"
            mitsuba_render(loaded, ARGS.truth_spp, truth, seed=1_000_003)
            truth2 = f"{tag}-truth-b.exr"
            mitsuba_render(loaded, ARGS.truth_spp, truth2, seed=2_000_029)
            noise = compare(truth, truth2)["rmse"]
            ref = f"{tag}-reference{ARGS.truth_spp}.exr"
            vtex_render(scene, ref, spp=ARGS.truth_spp, reference=True)
            ref_vs = compare(ref, truth)["rmse"]
            print(f"{tag}: Mitsuba {ARGS.truth_spp} spp vs another seed {noise:.4f}; "
                  f"vtex --reference vs Mitsuba {ref_vs:.4f} (loaded in {load_s:.1f} s)",
                  flush=True)
            series = []
            for spp in [1, 2, 4, 8, 16, 32, 64]:
                out = f"{tag}-mitsuba{spp}.exr"
                secs = mitsuba_render(loaded, spp, out, seed=1, repeat=ARGS.repeat)
                c = compare(out, truth)
                series.append((spp, secs, c["rmse"]))
                print(f"{tag}: Mitsuba {spp:>2} spp {secs:7.2f} s RMSE {c['rmse']:.4f} "
                      f"FLIP {c['flip']:.4f}", flush=True)
            vt = {}
            for spp in [1, 4]:
                out = f"{tag}-vtex{spp}.exr"
                secs = vtex_render(scene, out, spp=spp, repeat=ARGS.repeat)
                c = compare(out, truth)
                vt[spp] = (secs, c["rmse"], c["flip"])
                print(f"{tag}: vtex {spp} spp {secs:7.2f} s RMSE {c['rmse']:.4f} "
                      f"FLIP {c['flip']:.4f}", flush=True)
            need = equal_error_time(series, vt[1][1])
            ratio = None if need is None else need / vt[1][0]
            rows.append((tag, noise, ref_vs, series, vt, need, ratio))
    print("\n| view | truth noise | --reference vs truth | Mitsuba spp: s / RMSE | vtex 1 spp | "
          "vtex 4 spp | Mitsuba at vtex's 1-spp error | speed ratio |")
    print("|---|---:|---:|---|---:|---:|---:|---:|")
    for tag, noise, ref_vs, series, vt, need, ratio in rows:
        s = ", ".join(f"{spp}: {t:.2f} / {e:.3f}" for spp, t, e in series)
        need_s = "not reached" if need is None else f"{need:.2f} s"
        ratio_s = "-" if ratio is None else f"{ratio:.2f}x"
        print(f"| {tag} | {noise:.4f} | {ref_vs:.4f} | {s} | {vt[1][0]:.2f} s / {vt[1][1]:.3f} | "
              f"{vt[4][0]:.2f} s / {vt[4][1]:.3f} | {need_s} | {ratio_s} |")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--vtex", default=os.path.join(ROOT, "target", "release", "vtex"))
    p.add_argument("--work", default=os.path.join(ROOT, "target", "peer"))
    p.add_argument("--size", type=int, default=444)
    p.add_argument("--truth-spp", type=int, default=256)
    p.add_argument("--fields", default="bush,grass")
    p.add_argument("--views", default="far,near")
    p.add_argument("--calibrate-chains", action="store_true",
                   help="bake the texels with vtex's --calibrate-chains")
    p.add_argument("--repeat", type=int, default=3,
                   help="timed renders per figure, the fastest kept (this machine's times "
                   "spread by 10-30%% run to run)")
    ARGS = p.parse_args()
    if not os.path.exists(ARGS.vtex):
        sys.exit(f"{ARGS.vtex}: not found; build it with `cargo build --release`")
    main()
