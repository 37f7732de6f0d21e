"""Every LeRobot name lerobot-pad replaces at run time exists in the installed LeRobot (run on each
supported line by .ci/run): a LeRobot that moves one fails here, not in a user's run."""

from __future__ import annotations

import types

import pytest

from lerobot_pad import compat


@pytest.mark.parametrize("point", sorted(compat.PATCH_POINTS))
def test_every_patch_point_is_where_the_patch_looks(point):
    targets = compat.patch_targets(point)
    assert targets and all(callable(getattr(owner, name)) for owner, name in targets)


def test_the_eval_converters_of_this_line_are_patched(monkeypatch):
    from lerobot.scripts import lerobot_eval

    names = {name for _, name in compat.patch_targets("eval_camera_size")}
    # 0.4.4 converts with preprocess_observation alone; 0.5+ also has prepare_canonical_observation
    expected = {"preprocess_observation"} | ({"prepare_canonical_observation"}
                                             if compat.LEROBOT_VERSION.release >= (0, 5) else set())
    assert names == expected
    assert all(getattr(lerobot_eval, n) is not None for n in names)


def test_a_patch_is_undone_on_exit_and_after_an_error(monkeypatch):
    module = types.ModuleType("fake_lerobot_module")
    module.convert = lambda x: x
    original = module.convert
    monkeypatch.setitem(compat.PATCH_POINTS, "fake", (("fake_lerobot_module", "convert"),))
    monkeypatch.setattr(compat, "_module_exists", lambda name: name == "fake_lerobot_module")
    monkeypatch.setitem(__import__("sys").modules, "fake_lerobot_module", module)
    with compat.patched("fake", lambda f: lambda x: f(x) + 1):
        assert module.convert(1) == 2
    assert module.convert is original
    with pytest.raises(RuntimeError), compat.patched("fake", lambda f: lambda x: 0):
        raise RuntimeError("cut")
    assert module.convert is original
    monkeypatch.setitem(compat.PATCH_POINTS, "moved", (("fake_lerobot_module", "gone"),))
    with pytest.raises(AttributeError, match="has none of fake_lerobot_module.gone"):
        compat.patch_targets("moved")
