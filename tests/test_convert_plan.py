"""The conversion plan, directly: shard strings (``parse_shard``), the walk of a source folder
(``find_images``) and the jobs of a shard (``plan_jobs``), on odd inputs and odd folders."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest

from megaevent.convert import ConvertError, find_images, image_index, parse_shard, plan_jobs


@pytest.mark.parametrize("text, expected", [("0/1", (0, 1)), ("3/4", (3, 4)), (" 2 / 8 ", (2, 8)), ("07/10", (7, 10))])
def test_well_formed_shards_parse_to_k_and_n(text: str, expected) -> None:
    assert parse_shard(text) == expected


@pytest.mark.parametrize("text", ["3/2", "4/4", "0/0", "5/0"])
def test_shards_outside_0_to_n_are_refused(text: str) -> None:
    with pytest.raises(ConvertError, match=r"need 0 <= K < N"):
        parse_shard(text)


@pytest.mark.parametrize("text", ["-1/4", "1/-4", "a/b", "1/b", "", "/", "1/", "/4", "1/4/2", "1.0/4", "1 4", "1:4", "0x1/4"])
def test_malformed_shards_are_refused(text: str) -> None:
    with pytest.raises(ConvertError, match="shard must look like K/N"):
        parse_shard(text)


def test_every_shard_of_a_plan_is_a_disjoint_share_and_together_they_are_the_plan() -> None:
    sources = [f"d{i % 3}/img{i:03d}.jpg" for i in range(23)]
    sources.sort()
    whole, _ = plan_jobs(sources, ".png")
    n = 5
    shards = [plan_jobs(sources, ".png", (k, n))[0] for k in range(n)]
    assert sorted(j.source for s in shards for j in s) == [j.source for j in whole]
    # every N-th from the K-th of the sorted list, the job-array convention
    for k, jobs in enumerate(shards):
        assert [j.source for j in jobs] == sources[k::n]
    assert plan_jobs(sources[:2], ".png", (4, 5))[0] == []  # more shards than images: some are empty


def test_outputs_replace_only_the_last_suffix_and_keep_folders() -> None:
    jobs, clashes = plan_jobs(["a.b.jpg", "x/y/z.JPEG", "p.PNG"], ".npz")
    assert [j.output for j in jobs] == ["a.b.npz", "x/y/z.npz", "p.npz"] and clashes == []


def test_two_sources_of_one_output_name_the_first_converts_the_second_is_a_clash_in_its_own_shard() -> None:
    sources = sorted(["a.jpg", "a.png", "B.jpg", "b.jpeg", "c.jpg"])  # ['B.jpg', 'a.jpg', 'a.png', 'b.jpeg', 'c.jpg']
    jobs, clashes = plan_jobs(sources, ".png")
    assert [j.source for j in jobs] == ["B.jpg", "a.jpg", "c.jpg"]
    # b.jpeg would write b.png, which clashes with B.png on a case-insensitive disk
    assert [(c[0], c[1]) for c in clashes] == [("a.png", "a.png"), ("b.jpeg", "b.png")]
    assert "also the output of a.jpg" in clashes[0][2] and "also the output of B.jpg" in clashes[1][2]
    # Resolved on the whole list: each clash is reported by the shard that owns its index only.
    per_shard = [plan_jobs(sources, ".png", (k, 2)) for k in range(2)]
    assert [c[0] for c in per_shard[0][1]] == ["a.png"] and [c[0] for c in per_shard[1][1]] == ["b.jpeg"]
    assert sorted(j.source for s in per_shard for j in s[0]) == ["B.jpg", "a.jpg", "c.jpg"]


def test_an_image_draws_from_the_blake2b_64_of_its_relative_path() -> None:
    for rel in ["a.jpg", "sub/é.png", "x" * 300 + ".jpg"]:
        expected = int.from_bytes(hashlib.blake2b(rel.encode("utf-8"), digest_size=8).digest(), "little")
        assert image_index(rel) == expected
        assert plan_jobs([rel], ".png")[0][0].index == expected


def _touch(root: Path, *rels: str) -> None:
    for rel in rels:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(b"not decoded by the walk")


def test_the_walk_takes_image_suffixes_in_any_case_and_nothing_else(tmp_path: Path) -> None:
    _touch(tmp_path, "a.jpg", "b.JPG", "c.Jpeg", "d.png", "e.PNG", "f.gif", "g.jpg.txt", "hjpg", "i.tif", "j.webp", "k.jpe")
    assert find_images(tmp_path) == ["a.jpg", "b.JPG", "c.Jpeg", "d.png", "e.PNG"]


def test_the_walk_skips_hidden_files_and_folders_and_sorts_by_code_point(tmp_path: Path) -> None:
    _touch(tmp_path, ".x.jpg", "._y.jpg", ".hidden/a.jpg", "sub/.cache/b.jpg", "b/c.jpg", "b.jpg", "B.jpg", "a/z.png", "é.jpg", "z.jpg")
    (tmp_path / "empty").mkdir()
    assert find_images(tmp_path) == ["B.jpg", "a/z.png", "b.jpg", "b/c.jpg", "z.jpg", "é.jpg"]


def test_a_folder_named_like_an_image_is_walked_not_read(tmp_path: Path) -> None:
    _touch(tmp_path, "album.jpg/inner.jpg")
    assert find_images(tmp_path) == ["album.jpg/inner.jpg"]


def test_links_to_files_are_images_broken_links_and_fifos_are_problems(tmp_path: Path) -> None:
    _touch(tmp_path, "real.jpg")
    os.symlink(tmp_path / "real.jpg", tmp_path / "link.jpg")
    os.symlink(tmp_path / "missing.jpg", tmp_path / "broken.jpg")
    os.mkfifo(tmp_path / "pipe.png")
    problems: list = []
    assert find_images(tmp_path, problems=problems) == ["link.jpg", "real.jpg"]
    reasons = dict(problems)
    assert sorted(reasons) == ["broken.jpg", "pipe.png"]
    assert "broken symbolic link" in reasons["broken.jpg"] and "FIFO" in reasons["pipe.png"]


def test_the_destination_inside_the_source_is_not_walked(tmp_path: Path) -> None:
    _touch(tmp_path, "a.jpg", "out/a.png", "out/sub/b.png")
    os.symlink(tmp_path / "out", tmp_path / "also-out")
    assert find_images(tmp_path, exclude=tmp_path / "out") == ["a.jpg"]


def test_a_name_that_is_not_utf8_is_found_and_hashed_by_its_bytes(tmp_path: Path) -> None:
    raw = b"caf\xe9.jpg"  # Latin-1, not UTF-8
    try:
        with open(os.path.join(os.fsencode(tmp_path), raw), "wb") as f:
            f.write(b"x")
    except OSError as e:  # file systems that insist on UTF-8 names
        pytest.skip(f"cannot create a non-UTF-8 name here: {e}")
    found = find_images(tmp_path)
    assert [os.fsencode(r) for r in found] == [raw]
    assert image_index(found[0]) == int.from_bytes(hashlib.blake2b(raw, digest_size=8).digest(), "little")


def test_a_source_that_is_not_a_folder_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(OSError):
        find_images(tmp_path / "missing")
