"""`myodex buffers`: how many contacts and constraint rows each task's reference grasp needs, on the CPU.

Each task's reference frames are counted with MuJoCo C (`sim/grasp_buffers.py` says how and why), with several
contacts per convex pair and with one (`PhysicsCfg.multiccd`).

Against the gpu preset's buffers: each task's rows under the contact model the preset gives its object
(several for `multiccd_objects`), beside the rows the preset gives those worlds (`multiccd_njmax` or `njmax`).
A task whose reference needs more will overflow once a policy learns it; MuJoCo Warp reports that
(docs/reliability.md), training warns of it before its first iteration, and this says so without a GPU.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from myodex_warp.errors import MyoDexError
from myodex_warp.files import atomic_write_text
from myodex_warp.sim.grasp_buffers import reference_counts
from myodex_warp.sim.scene import load_task
from myodex_warp.tasks import registry

CONTACT_MODELS = {"several": True, "one": False}


@dataclass
class BuffersArgs:
  """Contacts and constraint rows of each task's reference grasp, against the gpu preset's buffers."""

  tasks: tuple[str, ...] = ("pretrain14",)
  """Tasks or splits."""
  ccd_iterations: int | None = 16
  """`opt.ccd_iterations` of the collision (the gpu preset's 16; None: the model's own, 35)."""
  json: str | None = None
  """Also write the rows as JSON to this file."""
  cache_dir: str | None = None


def task_row(name: str, args: BuffersArgs, preset) -> dict:
  """One task's counts under both contact models, and its rows against the gpu preset's (`preset`: a PhysicsCfg)."""
  scene = load_task(name, args.cache_dir)
  row = {"task": name, "object": scene.task.object, "frames": scene.reference.nframe}
  row.update({label: reference_counts(scene, multiccd, args.ccd_iterations) for label, multiccd in CONTACT_MODELS.items()})
  several = preset.several_contacts(scene.task.object)
  rows = preset.rows(several)
  counts = row["several" if several else "one"]
  row["preset"] = {
    "contacts_per_pair": "several" if several else "one",
    "nefc_max": counts["nefc_max"],
    "njmax": rows,
    "fits": counts["nefc_max"] <= rows,
    "ncon_max": counts["ncon_max"],
    "nconmax": preset.nconmax,
  }
  return row


def print_table(rows: list[dict]) -> None:
  """One line a task; then the contacts a world of the batch under the preset, which MuJoCo Warp's worlds share."""
  print(f"{'task':<24} {'object':<14} {'several: rows':>13} {'contacts':>8} {'one: rows':>10} {'contacts':>8}   "
        "gpu preset: rows / its buffer, contacts / slots a world")
  for r in rows:
    p = r["preset"]
    flag = "" if p["fits"] else "  needs more rows"
    print(f"{r['task']:<24} {r['object']:<14} {r['several']['nefc_max']:>13} {r['several']['ncon_max']:>8} "
          f"{r['one']['nefc_max']:>10} {r['one']['ncon_max']:>8}   {p['nefc_max']} / {p['njmax']}, {p['ncon_max']} / "
          f"{p['nconmax']} ({p['contacts_per_pair']}){flag}")
  mean = sum(r["preset"]["ncon_max"] for r in rows) / len(rows)
  print(f"a batch of these tasks in equal shares: {mean:.1f} contacts a world under the gpu preset, of its "
        f"{rows[0]['preset']['nconmax']} slots a world (MuJoCo Warp's broadphase pairs get as many, and can outnumber the contacts)")


def main(args: BuffersArgs) -> list[dict]:
  from myodex_warp.training.config import gpu_preset

  if args.ccd_iterations is not None and args.ccd_iterations < 1:
    raise MyoDexError(f"ccd_iterations is {args.ccd_iterations}; give at least 1, or None for the model's own (35)")
  preset = gpu_preset().env.physics
  rows = [task_row(task.name, args, preset) for task in registry.resolve(tuple(args.tasks))]
  print_table(rows)
  if args.json:
    atomic_write_text(Path(args.json), json.dumps({"ccd_iterations": args.ccd_iterations, "tasks": rows}, indent=1))
  return rows
