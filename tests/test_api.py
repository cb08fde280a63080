"""The public API: ``svo_infer.__all__`` is complete and every name in it exists."""

from __future__ import annotations

import svo_infer


def test_every_public_name_exists_once():
    names = svo_infer.__all__
    assert len(names) == len(set(names)), "duplicates in svo_infer.__all__"
    missing = [n for n in names if not hasattr(svo_infer, n)]
    assert not missing, f"in __all__ but not defined: {missing}"


def test_public_functions_and_classes_are_listed():
    """Everything importable from the package top level that is not a submodule or private
    is listed in ``__all__`` (so the list stays in sync with the imports)."""
    import types

    public = {
        n
        for n, v in vars(svo_infer).items()
        if not n.startswith("_")
        and not isinstance(v, types.ModuleType)
        and n not in {"annotations"}
    }
    assert public <= set(svo_infer.__all__), (
        f"not in __all__: {sorted(public - set(svo_infer.__all__))}"
    )


def test_sample_data_path():
    p = svo_infer.sample_data_path("merge/ngsim_merge.txt")
    assert p.endswith("ngsim_merge.txt")
