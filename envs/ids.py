"""One resolver of env ids for every command: mobman's ids and users' own ``module:id`` ids.

``gym.make`` accepts ``"package.module:namespace/Name-v0"``: it imports
``package.module`` (which registers the id) and then looks the id up.  That is
the only way a freshly spawned worker process can build an env registered
outside mobman.  :func:`resolve_env_id` does the same, once, at the boundary
where an id enters (a command line, a library call), and answers a bad id with
a :class:`ValueError` that names it: the module that failed to import, or the
id that no module registered, with the mobman ids listed.

It imports a module only because the caller named it.  Ids read back from
stored results must not go through here unless an env is really to be built:
a results folder is data, and reading it runs no code.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

#: Prefix of the ids mobman registers.
MOBMAN_NAMESPACE = "mobman/"


@dataclass(frozen=True)
class EnvIdParts:
    """An env id split as ``gym.make`` splits it.

    Attributes
    ----------
    module:
        The module to import first (``None`` for a plain id).
    name:
        The registered id, e.g. ``"mobman/Reach3R-v0"``.
    """

    module: str | None
    name: str


def split_env_id(env_id: str) -> EnvIdParts:
    """Split ``"module:id"`` (or a plain ``"id"``) without importing anything.

    Raises
    ------
    ValueError
        If ``env_id`` is not a non-empty string, has more than one ``:`` or an
        empty module or id part.
    """
    if not isinstance(env_id, str) or not env_id.strip():
        raise ValueError(f"env id must be a non-empty string, got {env_id!r}")
    if ":" not in env_id:
        return EnvIdParts(None, env_id)
    parts = env_id.split(":")
    if len(parts) != 2 or not parts[0] or not parts[1]:
        raise ValueError(f"env id {env_id!r} must be 'id' or 'module:id' (one ':', both parts non-empty)")
    return EnvIdParts(parts[0], parts[1])


def mobman_ids() -> list[str]:
    """The registered mobman ids, sorted (registers them first)."""
    import gymnasium as gym

    import mobman.envs  # noqa: F401  (registers the ids)

    return sorted(name for name in gym.registry if name.startswith(MOBMAN_NAMESPACE))


def resolve_env_id(env_id: str):
    """The :class:`gymnasium.envs.registration.EnvSpec` of ``env_id``, importing its module first.

    Parameters
    ----------
    env_id:
        A registered id (``"mobman/Reach3R-v0"``) or Gymnasium's
        ``"module:id"`` form, whose module registers the id when imported.

    Raises
    ------
    ValueError
        If the module cannot be imported (its name and the import error are
        in the message), or no module registered the id (the message lists
        the mobman ids).
    """
    import gymnasium as gym

    parts = split_env_id(env_id)
    known = mobman_ids()
    if parts.module is not None:
        try:
            importlib.import_module(parts.module)
        except Exception as error:  # any failure of user code on import
            raise ValueError(
                f"env id {env_id!r}: cannot import module {parts.module!r} ({type(error).__name__}: {error})"
            ) from None
    if parts.name not in gym.registry:
        where = f" (module {parts.module!r} was imported but registers no such id)" if parts.module else ""
        raise ValueError(
            f"unknown env id {env_id!r}{where}; registered mobman ids: {', '.join(known)}; "
            "an id of your own is given as 'module:id', the module registering it when imported"
        )
    return gym.spec(parts.name)


def make_env(env_id: str, env_kwargs: Mapping[str, Any] | None = None, **extra: Any):
    """``gym.make(env_id, **env_kwargs, **extra)`` of a registered id or a ``module:id`` (:func:`resolve_env_id`).

    The one place an env is built from a user's id and keywords: the
    harness, the training commands and the scripts take it.

    Raises
    ------
    ValueError
        For an unknown env id, a module that cannot be imported or keyword
        arguments the env refuses (naming them).
    """
    import gymnasium as gym

    spec = resolve_env_id(env_id)
    kwargs = {**dict(env_kwargs or {}), **extra}
    try:
        return gym.make(spec.id, **kwargs)
    except TypeError as error:
        raise ValueError(f"env {env_id} refuses the keyword arguments {sorted(kwargs)}: {error}") from None
    except gym.error.Error as error:
        raise ValueError(f"env {env_id}: {error}") from None
