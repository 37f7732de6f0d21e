"""Files replaced in one step (lerobot_pad.atomic): what every writer of the project's own files uses."""

from __future__ import annotations

import pytest

from lerobot_pad.atomic import replacing, write_text


def test_a_write_cut_off_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "meta" / "pad_mix.json"
    write_text(path, "old\n")
    with pytest.raises(KeyboardInterrupt), replacing(path) as tmp:
        tmp.write_text("half of the new")
        raise KeyboardInterrupt
    assert path.read_text() == "old\n"
    assert [p.name for p in path.parent.iterdir()] == ["pad_mix.json"]


def test_a_finished_write_replaces_the_file_and_keeps_the_suffix_writers_need(tmp_path):
    path = tmp_path / "new" / "episode.mp4"
    with replacing(path, suffix=".mp4") as tmp:
        assert tmp.suffix == ".mp4" and tmp.parent == path.parent and not tmp.exists()
        tmp.write_bytes(b"video")
    assert path.read_bytes() == b"video" and [p.name for p in path.parent.iterdir()] == ["episode.mp4"]
