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
    with pytest.raises(StoreError, match=f"\\['{EP}'\\].*no array 'action'.*--quarantine"):
        EpisodeWindows(store_copy)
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
