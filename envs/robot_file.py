"""Robot descriptions read from YAML or JSON files: data only, nothing in a file is executed.

A robot file holds the dict form of a :class:`~mobman.envs.robot.RobotDescription`
(:meth:`~mobman.envs.robot.RobotDescription.to_dict`), for instance::

    # my_robot.yml
    joints:
      - {kind: revolute, length: 0.5}
      - {kind: revolute, length: 0.5, lower: -2.0944, upper: 2.0944}
      - {kind: revolute, length: 0.4, lower: -2.0944, upper: 2.0944}
    q_star: [0.8, 1.5, 0.5]
    platform: {max_speed: 0.8, mass: 12.0}

``.yml`` and ``.yaml`` files are read with PyYAML's safe loader (the one of
``yaml.safe_load``: plain scalars, lists and mappings, no Python objects), with
aliases (``*name``) refused so that a small file cannot expand into a huge
structure; ``.json`` files with :func:`json.loads`.  Without a ``name`` the
robot is named after the file.  YAML 1.1 reads ``5e-1`` as text: write
``5.0e-1`` or ``0.5``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

from mobman.envs.robot import RobotDescription, format_value

#: File name endings read as robot files (case-insensitive).
SUFFIXES = (".yml", ".yaml", ".json")

#: Largest robot file read [bytes]; a description takes a few hundred.
MAX_FILE_SIZE = 1 << 20


def is_robot_file(value) -> bool:
    """Whether ``value`` is a path (text or ``os.PathLike``) whose name ends in one of :data:`SUFFIXES`."""
    if not isinstance(value, (str, os.PathLike)):
        return False
    name = os.fspath(value)
    return isinstance(name, str) and name.lower().endswith(SUFFIXES)


def load_robot(path: str | os.PathLike) -> RobotDescription:
    """Read a :class:`~mobman.envs.robot.RobotDescription` from a ``.yml``, ``.yaml`` or ``.json`` file.

    Raises
    ------
    ValueError
        Naming the file, when it does not exist or cannot be read, is not valid
        YAML / JSON, does not hold a mapping, or holds fields the description
        refuses (the message then names the field and the value too).
    """
    if not is_robot_file(path):
        raise ValueError(f"a robot file must end in one of {SUFFIXES}, got {format_value(path)}")
    file = Path(os.path.expanduser(os.fspath(path)))
    label = f"robot file {str(file)!r}"
    try:
        if file.stat().st_size > MAX_FILE_SIZE:
            raise ValueError(f"{label} is larger than {MAX_FILE_SIZE} bytes")
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{label} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"{label} is a directory") from None
    except UnicodeDecodeError:
        raise ValueError(f"{label} is not UTF-8 text") from None
    except OSError as error:
        raise ValueError(f"{label} cannot be read: {error.strerror or error}") from None
    data = _parse(text, file.suffix.lower() == ".json", label)
    if not isinstance(data, Mapping):
        raise ValueError(
            f"{label} must hold a mapping of RobotDescription fields (joints, q_star, ...), got {type(data).__name__}"
        )
    if "name" not in data:
        data = {**data, "name": file.stem}
    try:
        return RobotDescription.from_dict(data)
    except ValueError as error:
        raise ValueError(f"{label}: {error}") from None


def _parse(text: str, is_json: bool, label: str):
    """The data of a file's text; ``ValueError`` naming ``label`` and the place of a syntax error."""
    if is_json:
        try:
            return json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(
                f"{label} is not valid JSON: {error.msg} at line {error.lineno} column {error.colno}"
            ) from None
        except (ValueError, RecursionError) as error:  # e.g. an integer of more than 4300 digits
            raise ValueError(f"{label} is not valid JSON: {error}") from None
    import yaml

    try:
        return yaml.load(text, Loader=_loader())  # noqa: S506 (a SafeLoader subclass)
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        where = f" at line {mark.line + 1} column {mark.column + 1}" if mark is not None else ""
        raise ValueError(f"{label} is not valid YAML: {error.problem or error.context}{where}") from None
    except (yaml.YAMLError, ValueError, RecursionError) as error:
        raise ValueError(f"{label} is not valid YAML: {error}") from None


_LOADER = None


def _loader():
    """PyYAML's ``SafeLoader`` with aliases refused (built on first use: importing yaml costs time)."""
    global _LOADER
    if _LOADER is None:
        import yaml

        class NoAliasSafeLoader(yaml.SafeLoader):
            def compose_node(self, parent, index):
                if self.check_event(yaml.AliasEvent):
                    event = self.peek_event()
                    raise yaml.composer.ComposerError(
                        None, None, "aliases (*name) are not allowed in a robot file", event.start_mark
                    )
                return super().compose_node(parent, index)

        _LOADER = NoAliasSafeLoader
    return _LOADER
