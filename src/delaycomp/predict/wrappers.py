"""What the predictors that wrap another predictor share (the stale-sample guard, the forecast
combination): attribute delegation to the wrapped predictor, and their settings, each a
section of the packaged ``configs/predictors.toml``."""

from __future__ import annotations

from functools import cache
from typing import Any, TypeVar

from pydantic import ConfigDict, create_model

from delaycomp.config import load_toml, packaged_config

__all__ = ["Wrapper", "packaged_section"]


class Wrapper:
    """Mixin of a predictor that wraps another one, ``self.inner``: the attributes the wrapper
    lacks are the inner predictor's (``guard.features`` is ``guard.inner.features``)."""

    def __getattr__(self, name: str) -> Any:
        # Only called for names the wrapper itself lacks.
        if name == "inner":  # not set yet (e.g. while unpickling)
            raise AttributeError(name)
        return getattr(self.inner, name)


_Section = TypeVar("_Section")


@cache
def packaged_section(section: str, model: type[_Section]) -> _Section:
    """Section ``[section]`` of the packaged ``predictors.toml``, checked by ``model`` (the
    file's other sections belong to other predictors); ``model()`` where the section is absent."""
    file_model = create_model(f"_{section}_file", __config__=ConfigDict(extra="ignore"),
                              **{section: (model, model())})
    return getattr(load_toml(packaged_config("predictors.toml"), file_model), section)
