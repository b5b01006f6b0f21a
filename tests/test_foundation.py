"""Task registry, splits, references, scenes and the asset cache."""

import hashlib
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from myodex_warp.errors import MyoDexError
from myodex_warp.sim import assets, scene
from myodex_warp.tasks import reference as ref_lib
from myodex_warp.tasks import registry


def test_registry_lists_90_tasks_and_the_paper_splits():
  tasks = registry.all_tasks()
  assert len(tasks) == 90
  assert len({t.name for t in tasks}) == 90
  assert sum(t.paper for t in tasks) == 57
  assert [len(registry.split(s)) for s in ("pretrain14", "heldout43", "paper57", "all90")] == [14, 43, 57, 90]
  pre, held = {t.name for t in registry.split("pretrain14")}, {t.name for t in registry.split("heldout43")}
  assert not pre & held and pre | held == {t.name for t in registry.split("paper57")}
  assert registry.get_task("MyoHandCupDrink-v0") is registry.get_task("cup-drink1")
  assert registry.get_task("cup-drink1").reference == "MyoHand_cup_drink1.npz"
  assert len(registry.objects(registry.split("paper57"))) == 33


def test_piggybank_registry_bug_is_fixed_and_recorded():
  task = registry.get_task("MyoHandPiggybankPass-v0")
  assert task.object == "piggybank" and "wineglass" in task.note


def test_resolve_accepts_names_ids_splits_and_commas_once_each():
  got = registry.resolve(["cup-drink1,MyoHandAirplaneFly-v0", "pretrain14"])
  assert [t.name for t in got[:2]] == ["cup-drink1", "airplane-fly1"]
  assert len(got) == 14


@pytest.mark.parametrize("bad", ["cup-drinkk", "MyoHandNope-v0"])
def test_unknown_task_names_the_value_and_accepted_ones(bad):
  with pytest.raises(MyoDexError, match=rf"unknown task '{bad}'; accepted: .*airplane-fly1"):
    registry.resolve(bad)


def test_unknown_split():
  with pytest.raises(MyoDexError, match="unknown split 'pretrain15'; accepted: all90, heldout43, paper57, pretrain14"):
    registry.split("pretrain15")


@pytest.mark.parametrize("task", registry.split("paper57"), ids=lambda t: t.name)
def test_paper_tasks_compile_with_myosuite_dimensions(task):
  s = scene.load_task(task)
  m = s.model
  assert (m.nq, m.nv, m.nu, m.na, m.ntendon, m.nwrap) == (35, 35, 45, 39, 39, 315)
  assert m.opt.timestep == 0.002 and m.opt.integrator == 0 and m.opt.solver == 2 and m.opt.cone == 0
  r = s.reference
  n = r.nframe
  assert 42 <= n <= 100
  assert r.robot.shape == (n, 29) and r.object.shape == (n, 7) and r.robot_init.shape == (29,) and r.object_init.shape == (7,)
  np.testing.assert_allclose(np.diff(r.time), 0.02, atol=1e-9)
  # The pre-grasp puts the object body at object_init: slides (plus the body's 3.5 cm offset) and hinges.
  data = scene_data(s)
  np.testing.assert_allclose(data.xpos[s.object_body], r.object_init[:3] + [0, 0, 0.035], atol=1e-12)
  quat = r.object_init[3:] / np.linalg.norm(r.object_init[3:])
  assert abs(abs(np.dot(data.xquat[s.object_body], quat)) - 1.0) < 1e-9
  np.testing.assert_array_equal(data.qpos[:29], r.robot_init)


def scene_data(s):
  import mujoco

  data = mujoco.MjData(s.model)
  data.qpos[:] = s.qpos_init
  mujoco.mj_forward(s.model, data)
  return data


def test_all_90_tasks_have_their_reference_file():
  for task in registry.all_tasks():
    assert scene.reference_path(task).exists(), task.name


def test_object_pieces_match_the_brief():
  pieces = {o: scene.model_info(scene.load_task(t))["object_pieces"] for o, t in (("airplane", "airplane-fly1"), ("wineglass", "wineglass-drink2"), ("cup", "cup-drink1"), ("mug", "mug-drink3"))}
  assert pieces == {"airplane": 8, "wineglass": 34, "cup": 12, "mug": 14}


def test_reference_errors_name_the_file_and_problem(tmp_path):
  with pytest.raises(MyoDexError, match="does not exist"):
    ref_lib.load_reference(tmp_path / "missing.npz")
  good = scene.reference_path(registry.get_task("cup-drink1"))
  truncated = tmp_path / "truncated.npz"
  truncated.write_bytes(good.read_bytes()[:500])
  with pytest.raises(MyoDexError, match="corrupt or truncated"):
    ref_lib.load_reference(truncated)
  d = dict(np.load(good))
  d["robot"] = d["robot"][:, :20]
  wrong = tmp_path / "wrong.npz"
  np.savez(wrong, **d)
  with pytest.raises(MyoDexError, match=r"robot has shape \(\d+, 20\), expected \(\d+, 29\)"):
    ref_lib.load_reference(wrong)
  del d["robot"]
  np.savez(wrong, **d)
  with pytest.raises(MyoDexError, match=r"lacks the keys \['robot'\]"):
    ref_lib.load_reference(wrong)


def _tiny_archive(tmp_path, members):
  archive = tmp_path / "tiny.whl"
  with zipfile.ZipFile(archive, "w") as zf:
    for name, text in members.items():
      zf.writestr(name, text)
  digest = hashlib.sha256(archive.read_bytes()).hexdigest()
  return archive, assets.Manifest(package="tiny", version="1", filename="tiny.whl", sha256=digest, members=("a/",))


def test_fetch_extracts_only_manifest_members_and_is_idempotent(tmp_path):
  archive, manifest = _tiny_archive(tmp_path, {"a/x.txt": "x", "b/y.txt": "y"})
  cache = tmp_path / "cache"
  cache.mkdir()
  archive.rename(cache / "tiny.whl")
  root = assets.fetch(cache, manifest)
  assert (root / "a/x.txt").read_text() == "x" and not (root / "b").exists()
  assert assets.is_complete(cache, manifest)
  (root / "a/x.txt").write_text("kept")
  assert assets.fetch(cache, manifest) == root and (root / "a/x.txt").read_text() == "kept"


def test_half_extracted_cache_is_redone_and_bad_checksum_refused(tmp_path):
  archive, manifest = _tiny_archive(tmp_path, {"a/x.txt": "x"})
  cache = tmp_path / "cache"
  cache.mkdir()
  archive.rename(cache / "tiny.whl")
  partial = assets.extracted_dir(cache, manifest)
  (partial / "a").mkdir(parents=True)
  (partial / "a/partial.txt").write_text("killed mid-extraction")
  root = assets.fetch(cache, manifest)
  assert (root / "a/x.txt").exists() and not (root / "a/partial.txt").exists()
  bad = assets.Manifest(**{**manifest.__dict__, "sha256": "0" * 64, "version": "2"})
  with pytest.raises(MyoDexError, match=r"has sha256 [0-9a-f]{64}, expected 0{64}"):
    assets.fetch(cache, bad)


def test_two_processes_fetching_at_once_do_not_collide(tmp_path):
  archive, manifest = _tiny_archive(tmp_path, {f"a/{i}.txt": str(i) * 1000 for i in range(200)})
  cache = tmp_path / "cache"
  cache.mkdir()
  archive.rename(cache / "tiny.whl")
  code = (
    "import sys; from myodex_warp.sim import assets; "
    f"m = assets.Manifest(package='tiny', version='1', filename='tiny.whl', sha256='{manifest.sha256}', members=('a/',)); "
    f"print(assets.fetch(r'{cache}', m))"
  )
  procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) for _ in range(2)]
  outs = [p.communicate(timeout=60)[0].strip() for p in procs]
  assert all(p.returncode == 0 for p in procs) and outs[0] == outs[1]
  assert len(list((cache / "tiny-1" / "a").iterdir())) == 200


def test_offline_fetch_says_which_file_to_place_where(tmp_path, monkeypatch):
  manifest = assets.Manifest(package="myodex-no-such-package", version="0.0.0", filename="none.whl", sha256="0" * 64, members=("a/",))
  monkeypatch.setenv("PIP_INDEX_URL", "http://127.0.0.1:9/simple")
  monkeypatch.setenv("PIP_NO_INDEX", "1")
  with pytest.raises(MyoDexError, match=rf"place the file \(sha256 0{{64}}\) at {tmp_path}/none.whl"):
    assets.fetch(tmp_path, manifest)


def test_cli_tasks_and_info_and_clear_errors():
  def run(*args):
    return subprocess.run([sys.executable, "-m", "myodex_warp", *args], capture_output=True, text=True, timeout=120)

  out = run("tasks", "--split", "pretrain14", "--json")
  assert out.returncode == 0, out.stderr
  records = json.loads(out.stdout)
  assert len(records) == 14 and records[0]["name"] == "stamp-stamp1" and "pretrain14" in records[0]["splits"] and records[0]["frames"] > 0
  info = json.loads(run("info", "MyoHandWineglassDrink2-v0", "--json").stdout)
  assert (info["nq"], info["nu"], info["na"], info["ntendon"], info["nwrap"], info["object_pieces"]) == (35, 45, 39, 39, 315, 34)
  bad = run("info", "wineglass-drnk2")
  assert bad.returncode == 2 and bad.stderr.startswith("myodex: error: unknown task 'wineglass-drnk2'") and "Traceback" not in bad.stderr
  bad = run("tasks", "--split", "nope")
  assert bad.returncode == 2 and "unknown split 'nope'" in bad.stderr
