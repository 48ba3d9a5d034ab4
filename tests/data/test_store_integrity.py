"""The episode store never serves wrong data: checksums, missing chunks and arrays, verify, quarantine."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import zarr

from sg_bench.cli import main
from sg_bench.data.collect import collect
from sg_bench.data.dataset import EpisodeWindows
from sg_bench.data.store import DamagedEpisodeError, EpisodeStore, StoreError

ENV = "sg_bench/PineappleBowl-v0"
EP = "ep_000001"


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    path = tmp_path_factory.mktemp("integrity") / "pb"
    collect(ENV, 3, path, image_size=16, progress=False, git_commit="test")
    return path


@pytest.fixture
def store_copy(pristine, tmp_path):
    path = tmp_path / "pb"
    shutil.copytree(pristine, path)
    return path


def _chunk(path, array, index=0):
    files = sorted(p for p in (path / "episodes" / EP / array / "c").rglob("*") if p.is_file())
    return files[index]


def _assert_names(exc_info, array):
    assert isinstance(exc_info.value, DamagedEpisodeError)
    assert exc_info.value.damage.episode == EP and exc_info.value.damage.array == array
    assert f"episodes/{EP}/{array}" in str(exc_info.value) and "--quarantine" in str(exc_info.value)


def test_every_array_carries_checksums_and_zstd_checks_its_frames(pristine):
    store = EpisodeStore(pristine)
    group = store.open_episode(EP)
    assert group.attrs["checksum_algorithm"] == "crc32c"
    assert set(group.attrs["checksums"]) == set(group.array_keys())
    codecs = json.loads((pristine / "episodes" / EP / "action" / "zarr.json").read_text())["codecs"]
    assert {"name": "zstd", "configuration": {"level": 0, "checksum": True}} in codecs
    assert store.verify() == [] and store.verify(read_data=False) == []


def test_reads_through_selections_match_the_full_array(pristine):
    store = EpisodeStore(pristine)
    full = store.read_array(EP, "action")
    np.testing.assert_array_equal(store.read_array(EP, "action", sel=slice(3, 10)), full[3:10])
    np.testing.assert_array_equal(store.read_array(EP, "action", sel=(slice(3, 10), 2)), full[3:10, 2])
    np.testing.assert_array_equal(store.read_array(EP, "action", sel=-1), full[-1])
    np.testing.assert_array_equal(store.read_array(EP, "action", sel=np.array([5, 0, 5])), full[[5, 0, 5]])
    np.testing.assert_array_equal(store.read_array(EP, "action", sel=slice(None, None, -2)), full[::-2])


@pytest.mark.parametrize("array", ["action", "wrist_rgb"])
def test_a_deleted_chunk_is_an_error_not_zeros(store_copy, array):
    _chunk(store_copy, array).unlink()
    store = EpisodeStore(store_copy)
    with pytest.raises(StoreError) as exc:
        store.read_array(EP, array)
    _assert_names(exc, array)
    assert "missing" in str(exc.value)
    ds = EpisodeWindows(store_copy, obs_keys=("proprio", "wrist_rgb"), horizon=4, n_obs_steps=2, n_action_steps=2)
    first_of_ep = int(np.flatnonzero(ds.index[:, 0] == 1)[0])
    ds[0]  # episode 0 is sound and still served
    with pytest.raises(DamagedEpisodeError, match=f"{EP}/{array}"):
        ds[first_of_ep]
    for read_data in (True, False):  # the structural check finds a missing chunk without decoding
        damage = store.verify(read_data=read_data)
        assert [(d.episode, d.array) for d in damage] == [(EP, array)]


def test_sixteen_overwritten_bytes_in_a_compressed_action_chunk_are_caught(store_copy):
    chunk = _chunk(store_copy, "action")
    raw = bytearray(chunk.read_bytes())
    mid = len(raw) // 2
    raw[mid:mid + 16] = bytes(255 - b for b in raw[mid:mid + 16])
    chunk.write_bytes(bytes(raw))
    store = EpisodeStore(store_copy)
    with pytest.raises(StoreError) as exc:
        store.read_array(EP, "action")
    _assert_names(exc, "action")
    with pytest.raises(DamagedEpisodeError, match=f"{EP}/action"):
        EpisodeWindows(store_copy).stats(["action"])
    assert [(d.episode, d.array) for d in store.verify()] == [(EP, "action")]
    assert store.verify(read_data=False) == [], "the structure is intact; only reading the data finds it"


def test_a_rewritten_chunk_that_decodes_fails_its_crc(store_copy):
    """Valid zstd with other values (zstd's own checksum cannot see this): our per-chunk CRC32C does."""
    arr = zarr.open_array(str(store_copy / "episodes" / EP / "proprio"), mode="r+")
    arr[10] = arr[10] + 1e-3
    with pytest.raises(DamagedEpisodeError, match="checksum mismatch") as exc:
        EpisodeStore(store_copy).read_array(EP, "proprio")
    _assert_names(exc, "proprio")


def test_a_missing_array_names_the_episode(store_copy):
    shutil.rmtree(store_copy / "episodes" / EP / "action")
    ds = EpisodeWindows(store_copy)
    ds[0]  # the other episodes are still served
    with pytest.raises(DamagedEpisodeError, match=f"{EP}/action: the array's folder action/ is missing"):
        ds[int(np.flatnonzero(ds.index[:, 0] == 1)[0])]
    with pytest.raises(StoreError) as exc:
        EpisodeStore(store_copy).read_array(EP, "action")
    _assert_names(exc, "action")
    assert [(d.episode, d.array) for d in EpisodeStore(store_copy).verify(read_data=False)] == [(EP, "action")]


def test_plain_inspect_checks_structure_and_verify_reads_everything(store_copy, capsys):
    assert main(["inspect", str(store_copy)]) == 0
    assert "structure of 3 episode(s) ok" in capsys.readouterr().out
    chunk = _chunk(store_copy, "action")
    raw = bytearray(chunk.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    chunk.write_bytes(bytes(raw))
    assert main(["inspect", str(store_copy)]) == 0, "flipped bytes need the data read"
    assert "--verify" in capsys.readouterr().out
    assert main(["inspect", str(store_copy), "--verify"]) == 1
    out = capsys.readouterr().out
    assert f"episodes/{EP}/action" in out and "1 damaged episode(s)" in out and "--quarantine" in out
    _chunk(store_copy, "wrist_rgb").unlink()
    assert main(["inspect", str(store_copy)]) == 1, "a missing chunk is found without --verify"
    assert f"episodes/{EP}/wrist_rgb" in capsys.readouterr().out


def test_quarantine_then_collect_redoes_the_seed(store_copy, capsys):
    _chunk(store_copy, "wrist_rgb").unlink()
    before = EpisodeStore(store_copy).read_array("ep_000000", "action")
    assert main(["inspect", str(store_copy), "--verify", "--quarantine"]) == 1
    assert "moved 1 damaged episode(s)" in capsys.readouterr().out
    store = EpisodeStore(store_copy)
    assert store.episodes() == ["ep_000000", "ep_000002"] and store.quarantined() == [f"episodes/{EP}"]
    log = [json.loads(line) for line in (store_copy / "quarantine" / "log.jsonl").read_text().splitlines()]
    assert log[0]["episode"] == EP and "wrist_rgb" in log[0]["reasons"][0]
    assert 1 not in store.seeds_done()
    summary = collect(ENV, 3, store_copy, image_size=16, progress=False)
    assert summary["new_episodes"] == 1 and summary["episodes"] == 3 and summary["quarantined"] == 1
    store = EpisodeStore(store_copy)
    assert store.episodes() == ["ep_000000", EP, "ep_000002"] and store.verify() == []
    np.testing.assert_array_equal(store.read_array("ep_000000", "action"), before)
    assert main(["inspect", str(store_copy), "--verify"]) == 0


def test_quarantine_refused_while_a_writer_holds_the_lock(store_copy):
    with EpisodeStore(store_copy, mode="a"):
        with pytest.raises(StoreError, match="pid"):
            EpisodeStore(store_copy, mode="a").quarantine(EP)
    assert EP in EpisodeStore(store_copy).episodes()


def test_multi_chunk_arrays_are_checked_chunk_by_chunk(tmp_path):
    """Reads decode only the chunks they touch: a lost second chunk fails the reads that need it, not others."""
    value = np.random.default_rng(0).standard_normal((100, 64, 64)).astype(np.float32)  # 16 KiB/step: 64 per chunk
    with EpisodeStore(tmp_path / "s", meta={"env_id": "synthetic"}, mode="a") as store:
        store.write_episode(0, {"x": value}, {"steps": 100}, success=True)
    store = EpisodeStore(tmp_path / "s")
    assert len(store.open_episode("ep_000000").attrs["checksums"]["x"]) == 2
    np.testing.assert_array_equal(store.read_array("ep_000000", "x", sel=slice(60, 70)), value[60:70])
    np.testing.assert_array_equal(store.read_array("ep_000000", "x"), value)
    (tmp_path / "s" / "episodes" / "ep_000000" / "x" / "c" / "1" / "0" / "0").unlink()
    np.testing.assert_array_equal(store.read_array("ep_000000", "x", sel=slice(0, 64)), value[:64])
    with pytest.raises(DamagedEpisodeError, match=r"\['c/1/0/0'\] missing"):
        store.read_array("ep_000000", "x", sel=slice(60, 70))
    assert [d.array for d in store.verify(read_data=False)] == ["x"]


def test_a_store_without_checksums_is_refused_with_the_fix(store_copy):
    root = json.loads((store_copy / "zarr.json").read_text())
    root["attributes"]["format"] = "sg_bench.episodes/1"
    (store_copy / "zarr.json").write_text(json.dumps(root))
    with pytest.raises(StoreError, match="format 1 stores carry no checksums.*--overwrite"):
        EpisodeStore(store_copy)


# ------------------------------------------------------------------------------------ metadata is data too
def _edit_json(path, edit):
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def _other_episodes_served(path, pristine):
    good, fresh = EpisodeStore(pristine), EpisodeStore(path)
    for name in ("ep_000000", "ep_000002"):
        for key in ("action", "wrist_rgb", "proprio"):
            np.testing.assert_array_equal(fresh.read_array(name, key), good.read_array(name, key))


@pytest.mark.parametrize("array,dtype", [("action", "int32"), ("wrist_rgb", "int8")])
def test_an_edited_dtype_is_damage_not_reinterpreted_bytes(store_copy, pristine, array, dtype, capsys, tmp_path):
    _edit_json(store_copy / "episodes" / EP / array / "zarr.json", lambda d: d.update(data_type=dtype))
    with pytest.raises(DamagedEpisodeError, match="changed since it was written") as exc:
        EpisodeStore(store_copy).read_array(EP, array)
    _assert_names(exc, array)
    assert main(["inspect", str(store_copy)]) == 1, "a metadata edit is found without --verify"
    assert f"episodes/{EP}/{array}" in capsys.readouterr().out
    ds = EpisodeWindows(store_copy, obs_keys=("proprio", "wrist_rgb"), horizon=4, n_obs_steps=2, n_action_steps=2)
    ds[0]
    with pytest.raises(DamagedEpisodeError, match=f"{EP}/{array}"):
        ds[int(np.flatnonzero(ds.index[:, 0] == 1)[0])]
    _other_episodes_served(store_copy, pristine)
    assert main(["export-lerobot", str(store_copy), str(tmp_path / "lr")]) != 0
    assert f"{EP}/{array}" in capsys.readouterr().err


@pytest.mark.parametrize("steps", [60, 150])
def test_an_edited_episode_length_is_damage(store_copy, pristine, steps, capsys):
    group = store_copy / "episodes" / EP / "zarr.json"
    _edit_json(group, lambda d: d["attributes"].update(steps=steps))
    with pytest.raises(DamagedEpisodeError, match=f"episodes/{EP}: the episode's attributes") as exc:
        EpisodeStore(store_copy).read_array(EP, "action")
    assert exc.value.damage.array == ""
    with pytest.raises(DamagedEpisodeError, match=f"episodes/{EP}"):
        EpisodeWindows(store_copy)
    with pytest.raises(DamagedEpisodeError, match=f"episodes/{EP}"):
        EpisodeStore(store_copy).episode_length(EP)
    _other_episodes_served(store_copy, pristine)
    assert main(["inspect", str(store_copy)]) == 1
    assert f"episodes/{EP}: the episode's attributes" in capsys.readouterr().out
    # the usual fix restores a clean store
    assert main(["inspect", str(store_copy), "--quarantine"]) == 1
    collect(ENV, 3, store_copy, image_size=16, progress=False)
    assert main(["inspect", str(store_copy), "--verify"]) == 0
    np.testing.assert_array_equal(EpisodeStore(store_copy).read_array(EP, "action"),
                                  EpisodeStore(pristine).read_array(EP, "action"))


def test_a_deleted_array_metadata_file_says_so(store_copy):
    (store_copy / "episodes" / EP / "action" / "zarr.json").unlink()
    with pytest.raises(DamagedEpisodeError, match="metadata file action/zarr.json is missing") as exc:
        EpisodeStore(store_copy).read_array(EP, "action")
    _assert_names(exc, "action")
    assert [(d.episode, d.array) for d in EpisodeStore(store_copy).verify(read_data=False)] == [(EP, "action")]


def test_stray_folders_are_skipped_listed_and_never_fatal(store_copy, capsys):
    for split, name in (("episodes", "backup"), ("episodes", "tmpjunk"), ("failures", "ep_old")):
        (store_copy / split / name).mkdir(parents=True)
        (store_copy / split / name / "notes.txt").write_text("x")
    with pytest.warns(UserWarning, match="not episodes.*backup"):
        store = EpisodeStore(store_copy)
        assert store.episodes() == ["ep_000000", EP, "ep_000002"]
    assert store.strays() == ["backup", "tmpjunk"] and store.strays("failures") == ["ep_old"]
    assert store.seeds_done() == {0, 1, 2}
    assert main(["inspect", str(store_copy), "--verify"]) == 0
    out = capsys.readouterr().out
    assert "demos 3," in out and "['backup', 'tmpjunk']" in out and "['ep_old']" in out
    assert len(EpisodeWindows(store_copy)) > 0
    summary = collect(ENV, 4, store_copy, image_size=16, progress=False)  # resumes past the strays
    assert summary["episodes"] == 4 and summary["new_episodes"] == 1


def test_the_fingerprint_covers_the_data_and_inspect_prints_it(tmp_path, capsys):
    def store(name, value):
        with EpisodeStore(tmp_path / name, meta={"env_id": "synthetic"}, mode="a") as s:
            s.write_episode(0, {"x": value}, {"steps": len(value)}, success=True)
        return EpisodeStore(tmp_path / name)

    a = store("a", np.zeros((10, 3), np.float32))
    b = store("b", np.ones((10, 3), np.float32))
    assert a.fingerprint() != b.fingerprint(), "same names, steps and metadata: only the data differs"
    assert store("c", np.zeros((10, 3), np.float32)).fingerprint() == a.fingerprint()
    main(["inspect", str(tmp_path / "a")])
    assert f"fingerprint {a.fingerprint()}" in capsys.readouterr().out


def _random_edit(path, rng):
    """One random edit of file `path`: a flipped byte, a truncation, or (JSON) one value changed."""
    raw = path.read_bytes()
    kind = rng.integers(3)
    if path.name == "zarr.json" and kind == 0:
        doc = json.loads(raw)
        node, key = doc, None
        while True:  # walk to a random leaf
            keys = list(node) if isinstance(node, dict) else list(range(len(node)))
            if not keys:
                break
            key = keys[rng.integers(len(keys))]
            if isinstance(node[key], (dict, list)) and node[key]:
                node = node[key]
                continue
            break
        if key is None:
            return
        leaf = node[key]
        if isinstance(leaf, bool):
            node[key] = not leaf
        elif isinstance(leaf, (int, float)):
            node[key] = leaf + int(rng.integers(1, 5))
        elif isinstance(leaf, str):
            node[key] = leaf + "x" if leaf else "y"
        else:
            node[key] = 1
        path.write_text(json.dumps(doc))
    elif kind == 1 and raw:
        b = bytearray(raw)
        b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(b))
    else:
        path.write_bytes(raw[: int(rng.integers(len(raw) + 1))])


def test_any_single_edit_of_an_episode_file_serves_the_original_or_raises(pristine, tmp_path):
    """Property: a random edit of any file of an episode (chunks, array and group metadata) leaves every served
    value (arrays and attributes) equal to the original or raises the damage error: never a different value."""
    original = EpisodeStore(pristine)
    keys = original.array_keys(EP)
    want = {k: original.read_array(EP, k) for k in keys}
    want_attrs = dict(original.open_episode(EP).attrs)
    files = sorted(p.relative_to(pristine) for p in (pristine / "episodes" / EP).rglob("*") if p.is_file())
    rng = np.random.default_rng(0)
    raised = 0
    for trial in range(60):
        path = tmp_path / f"t{trial}"
        shutil.copytree(pristine / "episodes" / EP, path / "episodes" / EP)
        for name in ("zarr.json", "episodes/zarr.json", "failures"):
            src = pristine / name
            shutil.copytree(src, path / name) if src.is_dir() else shutil.copy(src, path / name)
        target = files[trial % len(files)] if trial < len(files) else files[rng.integers(len(files))]
        _random_edit(path / target, rng)
        store = EpisodeStore(path)
        try:
            assert dict(store.open_episode(EP).attrs) == want_attrs, target
            for k in keys:
                np.testing.assert_array_equal(store.read_array(EP, k), want[k], err_msg=str(target))
                assert store.read_array(EP, k).dtype == want[k].dtype, target
            assert store.episode_length(EP) == len(want["action"])
        except DamagedEpisodeError as exc:
            assert exc.damage.episode == EP
            raised += 1
        shutil.rmtree(path)
    assert raised >= 30, "most random edits change something"
