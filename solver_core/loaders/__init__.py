"""Network loaders: TNTP, GraphML, the Irish highway instance, and a format-dispatching `load_network`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from solver_core.errors import LoaderError
from solver_core.loaders.graphml import load_graphml, save_graphml
from solver_core.loaders.ireland import (
    IRISH_FOLDER,
    ChargingSite,
    IrishNetwork,
    dms_to_degrees,
    load_ireland,
    parse_power,
)
from solver_core.loaders.tntp import load_tntp
from solver_core.network import Network

__all__ = [
    "ChargingSite",
    "IrishNetwork",
    "dms_to_degrees",
    "load_graphml",
    "load_ireland",
    "load_network",
    "load_tntp",
    "parse_power",
    "save_graphml",
]


def load_network(path: str | Path, **opts: Any) -> Network:
    """Load a network, choosing the reader from the path; `opts` go to that reader.

    ``*.graphml`` -> `load_graphml`; ``*_net.tntp`` -> `load_tntp` (pass ``node_path=`` for
    coordinates); a directory holding ``Irish_Highway_Nodes.csv`` (or its Ireland-Highway
    parent) -> `load_ireland`, returning only its `.network` (call `load_ireland` for the
    sites and OD flows); ``*.json`` -> `solver_core.loaders.json_format.load_network_json`,
    imported only when needed.
    """
    p = Path(path)
    lower = p.name.lower()
    if p.is_dir():
        nodes_file = "Irish_Highway_Nodes.csv"
        if (p / nodes_file).is_file() or (p / IRISH_FOLDER / nodes_file).is_file():
            return load_ireland(p, **opts).network
        raise LoaderError(str(p), "directory without Irish_Highway_Nodes.csv: unknown network format")
    if lower.endswith(".graphml"):
        return load_graphml(p, **opts)
    if lower.endswith("_net.tntp"):
        return load_tntp(p, **opts)
    if lower.endswith(".json"):
        try:
            from solver_core.loaders.json_format import load_network_json
        except ImportError as exc:
            raise LoaderError(str(p), f"JSON networks need solver_core.loaders.json_format: {exc}") from exc
        result: Network = load_network_json(p, **opts)
        return result
    raise LoaderError(str(p), "unknown network format (need .graphml, _net.tntp, .json or an Irish folder)")
