"""The layers of docs/guides/architecture.md hold: every import in src/rtc goes to a lower layer."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "guides" / "architecture.md"


def _layers() -> dict[str, int]:
    """room -> layer, from the guide's table (``| layer | rooms | ... |``)."""
    layers = {}
    for line in GUIDE.read_text().splitlines():
        match = re.match(r"\|\s*(\d+)\s*\|([^|]+)\|", line)
        if match:
            for room in match.group(2).split(","):
                layers[room.strip()] = int(match.group(1))
    return layers


def _imports() -> set[tuple[str, str, str]]:
    """(room, imported room, file) for every ``rtc.*`` import anywhere in a module (lazy ones too)."""
    edges = set()
    for path in (ROOT / "src" / "rtc").rglob("*.py"):
        parts = path.relative_to(ROOT / "src").with_suffix("").parts
        if parts[1] == "__init__":  # the package root re-exports the core's public names
            continue
        room = parts[1]
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "rtc":
                mod = node.module.split(".")
                names = [mod[1]] if len(mod) > 1 else [a.name for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name.split(".")[1] for a in node.names if a.name.startswith("rtc.")]
            edges |= {(room, target, str(path.relative_to(ROOT))) for target in names if target != room}
    return edges


def test_every_room_is_in_the_guides_table():
    rooms = {p.stem if p.is_file() else p.name for p in (ROOT / "src" / "rtc").iterdir()}
    rooms = {r for r in rooms if not r.startswith(("__", ".")) and not r.endswith(".egg-info")}
    assert rooms - {"py"} <= set(_layers()), sorted(rooms - set(_layers()))


def test_no_room_imports_a_room_above_or_beside_it():
    layers = _layers()
    upward = [
        f"{file}: {room} (layer {layers[room]}) imports {target} (layer {layers[target]})"
        for room, target, file in sorted(_imports())
        if not (layers[target] < layers[room] or layers[target] == layers[room] == 0)
    ]
    assert not upward, "\n".join(upward)


def test_moved_modules_keep_their_old_import_paths():
    """``rtc.analytic`` and ``rtc.correction`` are the moved modules themselves (one set of classes:
    an isinstance check across the two paths holds), and ``rtc.models`` re-exports the flow policy."""
    import rtc
    import rtc.analytic
    import rtc.models.analytic
    import rtc.models.correction
    import rtc.models.flow
    from rtc.correction import CorrectionHead
    from rtc.models import FlowMixer

    assert rtc.analytic is rtc.models.analytic and rtc.analytic.obstacle_field is rtc.models.analytic.obstacle_field
    assert CorrectionHead is rtc.models.correction.CorrectionHead and FlowMixer is rtc.models.flow.FlowMixer
    assert rtc.analytic is rtc.models.analytic  # the package's lazy attribute too
    # the lazy re-export list is kept by hand (importing flow to derive it would load Flax): it must
    # name every public class, function and constant the flow module defines
    public = {
        n
        for n, v in vars(rtc.models.flow).items()
        if not n.startswith("_") and (getattr(v, "__module__", None) == "rtc.models.flow" or n.isupper())
    }
    assert public == set(rtc.models.__all__), sorted(public ^ set(rtc.models.__all__))
