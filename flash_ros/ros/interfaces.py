"""Message types from the interface packages' own `.msg` files (found through the ament index).

Every layout flash_ros reads or writes without rclpy (rosbags bags, raw CDR on DDS) is
registered here from the installed package (`share/<pkg>/msg/*.msg`), never typed by hand:
flash_msgs (ours; falls back to this checkout's interfaces/ when not installed) and
autoware_perception_msgs (Autoware's, built from its upstream sources).
"""

from __future__ import annotations

from pathlib import Path

_REGISTERED: dict[tuple[int, str], list[str]] = {}  # (id of the typestore, package) -> its message names
SOURCE_FALLBACK = {'flash_msgs': Path(__file__).resolve().parents[2] / 'interfaces' / 'flash_msgs' / 'msg'}


def msg_folder(pkg: str) -> Path:
    """share/<pkg>/msg of the installed package (ament index); flash_msgs also from the source checkout."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:  # no ROS 2 Python packages here (the ROS-free platform run)
        pass
    else:
        try:
            folder = Path(get_package_share_directory(pkg)) / 'msg'
            if folder.is_dir():
                return folder
        except PackageNotFoundError:
            pass
    here = SOURCE_FALLBACK.get(pkg)
    if here is not None and here.is_dir():
        return here
    raise FileNotFoundError(f'interface package {pkg} not found in the ament index (AMENT_PREFIX_PATH): build it '
                            '(`make build`) and `source install/setup.bash`, or source the workspace that has it')


def register(typestore, pkg: str) -> list[str]:
    """Register every message of `pkg` in a rosbags typestore from its .msg files (idempotent); their names."""
    from rosbags.typesys import get_types_from_msg

    done = _REGISTERED.get((id(typestore), pkg))
    if done is not None and all(n in typestore.types for n in done):
        return done
    folder = msg_folder(pkg)
    names = [f'{pkg}/msg/{p.stem}' for p in sorted(folder.glob('*.msg'))]
    if not names:
        raise FileNotFoundError(f'{folder}: no .msg files')
    if not all(n in typestore.types for n in names):
        types = {}
        for path, name in zip(sorted(folder.glob('*.msg')), names, strict=True):
            types.update(get_types_from_msg(path.read_text(), name))
        typestore.register(types)
    _REGISTERED[(id(typestore), pkg)] = names
    return names
