"""Registers and stack of MuJoCo Warp's convex-collision kernels for a CUDA architecture, per block size.

    python scripts/ccd_kernel_resources.py [--arch 90] [--ccd-iterations 16] [--block-dims 32 64 128] [--no-multiccd]
        [--smem-spilling] [--out F]

It builds the pretraining scene's convex-collision kernels (one per geom pair type, as a step would) with each
`PhysicsCfg.ccd_block_dim`, compiles them ahead of time with Warp's NVRTC, which needs no GPU, and reads each
kernel's register count and per-thread stack frame from the cubin's `.nv.info` attributes. The kernels are
declared with launch bounds of (block_dim, 8 blocks per multiprocessor), so a multiprocessor's 65,536
registers cap each thread at 65536 / (8 · block_dim): what does not fit spills to the stack, which lives in
local (global) memory. The table predicts which settings are worth timing on a GPU (`gpu_bench.sh physics`).
`--smem-spilling` compiles the kernels with Warp's `enable_cuda_smem_spilling` (CUDA 13: spills go to shared
memory); a kernel that ptxas refuses is reported with the error instead of its resources.
"""

from __future__ import annotations

import argparse
import json
import struct
import tempfile
import time
from pathlib import Path

import warp as wp

# .nv.info attribute codes (CUDA's EIATTR_*) and the attribute formats that carry a payload.
_ATTRIBUTES = {0x2F: "registers", 0x11: "frame_bytes"}
_EIFMT_NVAL, _EIFMT_BVAL, _EIFMT_HVAL, _EIFMT_SVAL = 1, 2, 3, 4


def cubin_resources(path: Path) -> dict[str, dict[str, int]]:
  """{function name: {"registers": n, "frame_bytes": n}} from the `.nv.info` sections of an ELF cubin."""
  data = path.read_bytes()
  (shoff,) = struct.unpack_from("<Q", data, 0x28)
  shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
  # (name, type, flags, addr, offset, size, link, info, addralign, entsize) of each section header.
  sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]

  def string(table: tuple, offset: int) -> str:
    start = table[4] + offset
    return data[start : data.index(b"\0", start)].decode()

  symtab = next(s for s in sections if s[1] == 2)

  def symbol(index: int) -> str:
    (name,) = struct.unpack_from("<I", data, symtab[4] + index * 24)
    return string(sections[symtab[6]], name)

  out: dict[str, dict[str, int]] = {}
  for section in sections:
    if not string(sections[shstrndx], section[0]).startswith(".nv.info"):
      continue
    at, end = section[4], section[4] + section[5]
    while at < end:
      fmt, attribute = data[at], data[at + 1]
      if fmt == _EIFMT_SVAL:
        (size,) = struct.unpack_from("<H", data, at + 2)
        payload, at = data[at + 4 : at + 4 + size], at + 4 + size
      else:
        payload, at = b"", at + {_EIFMT_NVAL: 2, _EIFMT_BVAL: 4, _EIFMT_HVAL: 4}[fmt]
      if attribute in _ATTRIBUTES and len(payload) >= 8:
        function, value = struct.unpack_from("<II", payload)
        out.setdefault(symbol(function), {})[_ATTRIBUTES[attribute]] = value
  return out


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--arch", type=int, default=90, help="CUDA architecture (90: H100 and H200)")
  parser.add_argument("--ccd-iterations", type=int, default=16, help="GJK/EPA iterations (the gpu preset's 16)")
  parser.add_argument("--block-dims", type=int, nargs="+", default=[32, 64, 128])
  parser.add_argument("--multiccd", action=argparse.BooleanOptionalAction, default=True,
                      help="several contacts per pair (MuJoCo's default); --no-multiccd as PhysicsCfg(multiccd=False)")
  parser.add_argument("--smem-spilling", action="store_true", help="compile with Warp's enable_cuda_smem_spilling")
  parser.add_argument("--out", default="ccd_kernel_resources.json")
  args = parser.parse_args()

  import numpy as np
  from mujoco_warp._src import collision_convex
  from mujoco_warp._src.collision_driver import MJ_COLLISION_TABLE
  from mujoco_warp._src.math import upper_trid_index
  from mujoco_warp._src.types import CollisionType, DisableBit, GeomType

  from myodex_warp.sim import mixed as mixed_lib
  from myodex_warp.sim.physics import check_ccd_block_dim
  from myodex_warp.sim.scene import load_task
  from myodex_warp.tasks import registry

  for block_dim in args.block_dims:
    check_ccd_block_dim(block_dim)
  wp.config.quiet = True
  scenes = [load_task(t) for t in registry.resolve("pretrain14")]
  mixed = mixed_lib.build_for_worlds(scenes, np.arange(len(scenes)))
  mixed_lib.set_options(mixed.model, multiccd=args.multiccd)
  m = mixed_lib.put_mixed(mixed, wp.get_device("cpu"))
  use_multiccd = (m.opt.disableflags & DisableBit.MULTICCD) == 0
  rows = []
  with tempfile.TemporaryDirectory() as tmp:
    for block_dim in args.block_dims:
      for (type1, type2), kind in MJ_COLLISION_TABLE.items():
        index = upper_trid_index(len(GeomType), type1.value, type2.value)
        npair = int(m.geom_pair_type_count[index])
        if kind != CollisionType.CONVEX or npair == 0 or GeomType.HFIELD in (type1, type2):
          continue
        # The arguments convex_narrowphase builds its kernel with (epa_iterations = ccd_iterations without box pairs).
        kernel = collision_convex.ccd_kernel_builder(
          type1.value, type2.value, args.ccd_iterations, args.ccd_iterations, use_multiccd, index, block_dim, int(m.opt.warn_overflow)
        )
        if args.smem_spilling:
          # Warp merges a kernel's options into its module's when it generates the source, so this reaches NVRTC.
          kernel.options["enable_cuda_smem_spilling"] = True
        row = {"block_dim": block_dim, "pair": f"{type1.name.lower()}-{type2.name.lower()}", "geom_pairs": npair,
               "register_cap": min(255, 65536 // (8 * block_dim))}
        start = time.perf_counter()
        directory = Path(tmp) / f"{block_dim}_{type1.name}_{type2.name}"
        try:
          wp.compile_aot_module(kernel.module, arch=args.arch, module_dir=directory, use_ptx=False)
        except Exception as error:  # noqa: BLE001 - Warp raises a bare Exception; ptxas's message is on the console.
          rows.append({**row, "error": str(error)})
          print(f"block {block_dim:>4}  {row['pair']:<20} {npair:>5} pairs  not compiled: {error}", flush=True)
          continue
        seconds = time.perf_counter() - start
        resources = {}
        for cubin in directory.rglob("*.cubin"):
          resources.update(cubin_resources(cubin))
        (usage,) = [v for name, v in resources.items() if "ccd_kernel" in name]
        rows.append({**row, **usage, "nvrtc_s": seconds})
        r = rows[-1]
        print(f"block {block_dim:>4}  {r['pair']:<20} {npair:>5} pairs  registers {r['registers']:>3} (cap {r['register_cap']:>3})"
              f"  stack {r['frame_bytes']:>5} B/thread  NVRTC {seconds:5.1f} s", flush=True)
  doc = {"arch": args.arch, "ccd_iterations": args.ccd_iterations, "multiccd": use_multiccd, "smem_spilling": args.smem_spilling, "warp": wp.__version__, "date": time.strftime("%Y-%m-%d"), "rows": rows}
  Path(args.out).write_text(json.dumps(doc, indent=1))
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
