#!/usr/bin/python3
"""Read a `vtex export --to vdb` file with OpenVDB's own library (Debian's python3-openvdb)
and check it against the Mitsuba grids vtex exported from the same texel level (written by a
separate encoder, read here by the .vol spec): same voxels, same values, the texel's box.

Usage: check_openvdb.py FILE.vdb MITSUBA_DIR
Exit 0 when every check holds; a one-line reason and exit 1 otherwise.
"""
import struct
import sys

import numpy as np
import pyopenvdb as vdb


def read_vol(path):
    b = open(path, "rb").read()
    assert b[:4] == b"VOL\x03", f"{path}: not a version-3 .vol file"
    enc, x, y, z, ch = struct.unpack("<5i", b[4:24])
    assert enc == 1, f"{path}: encoding {enc}, expected float32"
    bbox = struct.unpack("<6f", b[24:48])
    data = np.frombuffer(b[48:], dtype="<f4").reshape(z, y, x, ch)
    # To [x, y, z, channel], the order OpenVDB's copyToArray fills.
    return np.ascontiguousarray(data.transpose(2, 1, 0, 3)), bbox


def fail(why):
    print(f"check_openvdb: {why}")
    sys.exit(1)


def main(vdb_path, mitsuba_dir):
    density, bbox = read_vol(f"{mitsuba_dir}/density.vol")
    albedo, _ = read_vol(f"{mitsuba_dir}/albedo.vol")
    sggx, _ = read_vol(f"{mitsuba_dir}/sggx.vol")
    n = density.shape[0]
    grids, meta = vdb.readAll(vdb_path)
    by_name = {g.name: g for g in grids}
    want = ["density", "sggx_xx", "sggx_yy", "sggx_zz", "sggx_xy", "sggx_xz", "sggx_yz", "albedo"]
    if sorted(by_name) != sorted(want):
        fail(f"grids {sorted(by_name)}, expected {sorted(want)}")
    occupied = density[..., 0] > 0
    for i, name in enumerate(want[:7]):
        g = by_name[name]
        if not isinstance(g, vdb.FloatGrid):
            fail(f"{name} is a {type(g).__name__}, expected a FloatGrid")
        a = np.zeros((n, n, n), dtype=np.float32)
        g.copyToArray(a)
        ref = density[..., 0] if i == 0 else sggx[..., i - 1]
        ref = np.where(occupied, ref, 0.0)
        if not np.array_equal(a, ref):
            fail(f"{name}: {np.count_nonzero(a != ref)} voxels differ from the .vol grid")
        if g.activeVoxelCount() != np.count_nonzero(occupied):
            fail(f"{name}: {g.activeVoxelCount()} active voxels, expected {np.count_nonzero(occupied)}")
    g = by_name["albedo"]
    if not isinstance(g, vdb.Vec3SGrid):
        fail(f"albedo is a {type(g).__name__}, expected a Vec3SGrid")
    a = np.zeros((n, n, n, 3), dtype=np.float32)
    g.copyToArray(a)
    if not np.array_equal(a, np.where(occupied[..., None], albedo, 0.0)):
        fail("albedo differs from the .vol grid")
    lo, hi = np.array(bbox[:3]), np.array(bbox[3:])
    vs = (hi - lo) / n
    d = by_name["density"]
    first = np.array(d.transform.indexToWorld((0, 0, 0)))
    if not np.allclose(first, lo + 0.5 * vs, rtol=0, atol=1e-6 * np.abs(hi - lo).max()):
        fail(f"voxel (0,0,0) at {first}, expected {lo + 0.5 * vs}")
    if not np.allclose(d.transform.voxelSize(), vs, rtol=1e-6):
        fail(f"voxel size {d.transform.voxelSize()}, expected {vs}")
    if d.gridClass != vdb.GridClass.FOG_VOLUME:
        fail(f"density's class is {d.gridClass}, expected a fog volume")
    print(
        f"check_openvdb: {vdb_path}: {len(grids)} grids, {np.count_nonzero(occupied)} active voxels of {n}^3,"
        f" values equal to the Mitsuba grids (OpenVDB {'.'.join(map(str, vdb.LIBRARY_VERSION))})"
    )


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print(__doc__)
        sys.exit(2)
    main(sys.argv[1], sys.argv[2])
