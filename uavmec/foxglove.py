"""Foxglove views of a run: the well-known `foxglove.*` JSON schemas and the messages the recorder derives.

A recording carries, beside the raw Zenoh channels, three kinds of channel that Foxglove's panels
understand with no converter or user script:

* `/foxglove/uav/<k>/location` (`foxglove.LocationFix`, Map panel): UAV k's position every slot,
  georeferenced from the scenario's area corner (`Area.origin_lat_deg`, `origin_lon_deg`) with the
  MAVLink layer's flat-earth conversion (`protocol.mavlink.ned_to_geodetic`: x is north, y is east).
  WorldSlot carries no altitude: the fix is at the area's ground altitude.
* `/foxglove/scene` (`foxglove.SceneUpdate`, 3D panel): every slot, a sphere per UAV, its coverage
  disc (radius r_c) and a label, in frame `area` (x, y the twin's ground coordinates in metres, z up).
* `/foxglove/urgency` (`foxglove.Grid`, 3D panel): each UrgencyMap as a float32 grid in frame `area`,
  so the UAVs move over the urgency map.

The schemas are written here from Foxglove's published message definitions (only the fields these
messages use are constrained; the rest are declared so the schema stays a faithful subset). Times in
these messages are the recording's log time (wall clock): what Foxglove plays back by.
"""

from __future__ import annotations

import base64
import json
from typing import Any

import numpy as np

from protocol.mavlink import GeoOrigin, ned_to_geodetic
from protocol.messages import UrgencyMap, WorldSlot

FRAME = "area"
"""Frame of the 3D views: the twin's ground coordinates (x, y in metres), z up."""
LOCATION_TOPIC = "/foxglove/uav/{k}/location"
SCENE_TOPIC = "/foxglove/scene"
GRID_TOPIC = "/foxglove/urgency"

_NUM: dict[str, Any] = {"type": "number"}


def _time(desc: str) -> dict[str, Any]:
    return {"type": "object", "title": "time", "description": desc,
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
            "required": ["sec", "nsec"]}


def _obj(title: str, names: str, desc: str = "") -> dict[str, Any]:
    """An object of number fields (Vector3 'xyz', Quaternion 'xyzw', Color 'rgba', Vector2 'xy')."""
    return {"title": title, "description": desc, "type": "object",
            "properties": {n: dict(_NUM) for n in names}, "required": list(names)}


def _pose(desc: str) -> dict[str, Any]:
    return {"title": "foxglove.Pose", "description": desc, "type": "object",
            "properties": {"position": _obj("foxglove.Vector3", "xyz", "position"),
                           "orientation": _obj("foxglove.Quaternion", "xyzw", "orientation")},
            "required": ["position", "orientation"]}


def _enum(title: str, values: dict[str, int]) -> dict[str, Any]:
    return {"title": title, "oneOf": [{"title": n, "const": v} for n, v in values.items()]}


def _doc(title: str, desc: str, props: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "description": desc,
            "type": "object", "properties": props, "required": required}


_KEY_VALUE = {"title": "foxglove.KeyValuePair", "type": "object",
              "properties": {"key": {"type": "string"}, "value": {"type": "string"}}, "required": ["key", "value"]}

LOCATION_FIX: dict[str, Any] = _doc(
    "foxglove.LocationFix", "A navigation satellite fix for any Global Navigation Satellite System", {
        "timestamp": _time("Timestamp of the message"),
        "frame_id": {"type": "string", "description": "Frame for the sensor"},
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in meters"},
        "position_covariance": {"type": "array", "items": dict(_NUM), "minItems": 9, "maxItems": 9,
                                "description": "Position covariance (m^2), ENU, row-major"},
        "position_covariance_type": _enum("foxglove.PositionCovarianceType",
                                          {"UNKNOWN": 0, "APPROXIMATED": 1, "DIAGONAL_KNOWN": 2, "KNOWN": 3}),
        "heading": {"type": "number", "description": "Heading (yaw), radians clockwise from north"},
        "color": _obj("foxglove.Color", "rgba", "Color used to visualize the location"),
        "metadata": {"type": "array", "items": _KEY_VALUE},
    }, ["timestamp", "frame_id", "latitude", "longitude", "altitude", "position_covariance",
        "position_covariance_type"])

_NUMERIC_TYPE = _enum("foxglove.NumericType", {"UNKNOWN": 0, "UINT8": 1, "INT8": 2, "UINT16": 3, "INT16": 4,
                                               "UINT32": 5, "INT32": 6, "FLOAT32": 7, "FLOAT64": 8})
GRID: dict[str, Any] = _doc("foxglove.Grid", "A 2D grid of data", {
    "timestamp": _time("Timestamp of grid"),
    "frame_id": {"type": "string", "description": "Frame of reference"},
    "pose": _pose("Origin of the grid's corner relative to the frame; the grid lies in its x-y plane"),
    "column_count": {"type": "integer", "minimum": 0, "description": "Number of grid columns"},
    "cell_size": _obj("foxglove.Vector2", "xy", "Size of a cell along x and y"),
    "row_stride": {"type": "integer", "minimum": 0, "description": "Bytes between rows in data"},
    "cell_stride": {"type": "integer", "minimum": 0, "description": "Bytes between cells within a row"},
    "fields": {"type": "array", "items": {
        "title": "foxglove.PackedElementField", "type": "object",
        "properties": {"name": {"type": "string"}, "offset": {"type": "integer", "minimum": 0},
                       "type": _NUMERIC_TYPE}, "required": ["name", "offset", "type"]}},
    "data": {"type": "string", "contentEncoding": "base64",
             "description": "Cell data, row-major (y-major) order, interpreted using fields"},
}, ["timestamp", "frame_id", "pose", "column_count", "cell_size", "row_stride", "cell_stride", "fields", "data"])

_SPHERE = {"title": "foxglove.SpherePrimitive", "type": "object",
           "properties": {"pose": _pose("Centre and orientation"), "size": _obj("foxglove.Vector3", "xyz", "Size"),
                          "color": _obj("foxglove.Color", "rgba", "Color")},
           "required": ["pose", "size", "color"]}
_TEXT = {"title": "foxglove.TextPrimitive", "type": "object",
         "properties": {"pose": _pose("Position of the text's centre"), "billboard": {"type": "boolean"},
                        "font_size": dict(_NUM), "scale_invariant": {"type": "boolean"},
                        "color": _obj("foxglove.Color", "rgba", "Color"), "text": {"type": "string"}},
         "required": ["pose", "billboard", "font_size", "scale_invariant", "color", "text"]}
_PRIMITIVES = ("arrows", "cubes", "cylinders", "lines", "triangles", "models")
SCENE_UPDATE: dict[str, Any] = _doc("foxglove.SceneUpdate", "An update to the entities displayed in a 3D scene", {
    "deletions": {"type": "array", "items": {
        "title": "foxglove.SceneEntityDeletion", "type": "object",
        "properties": {"timestamp": _time("Only matching entities earlier than this are deleted"),
                       "type": _enum("foxglove.SceneEntityDeletionType", {"MATCHING_ID": 0, "ALL": 1}),
                       "id": {"type": "string"}}, "required": ["timestamp", "type", "id"]}},
    "entities": {"type": "array", "items": {
        "title": "foxglove.SceneEntity", "type": "object",
        "properties": {
            "timestamp": _time("Timestamp of the entity"),
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": {"type": "object", "title": "duration",
                         "properties": {"sec": {"type": "integer"},
                                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
                         "required": ["sec", "nsec"]},
            "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array", "items": _KEY_VALUE},
            "spheres": {"type": "array", "items": _SPHERE},
            "texts": {"type": "array", "items": _TEXT},
            **{name: {"type": "array", "items": {"type": "object"}} for name in _PRIMITIVES},
        },
        "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "spheres", "texts",
                     *_PRIMITIVES]}},
}, ["deletions", "entities"])

SCHEMAS: dict[str, dict[str, Any]] = {s["title"]: s for s in (LOCATION_FIX, GRID, SCENE_UPDATE)}
"""Every Foxglove schema the recorder writes, by name ('foxglove.LocationFix', ...)."""


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], sort_keys=True).encode()


# ---------------------------------------------------------------------------------------------
# Messages


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _color(k: int, alpha: float = 1.0) -> dict[str, float]:
    """A distinct colour per UAV (golden-angle hues), as Foxglove's rgba in [0, 1]."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb((k * 0.618034) % 1.0, 0.85, 0.95)
    return {"r": round(r, 4), "g": round(g, 4), "b": round(b, 4), "a": alpha}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def location_fixes(m: WorldSlot, origin: GeoOrigin, t_ns: int) -> list[dict[str, Any]]:
    """One LocationFix per UAV from a WorldSlot (index k is UAV k)."""
    out = []
    for k, (x, y) in enumerate(zip(m.uav_x_m, m.uav_y_m, strict=True)):
        lat, lon, alt = ned_to_geodetic(origin, x, y, 0.0)
        out.append({"timestamp": _stamp(t_ns), "frame_id": f"uav-{k}", "latitude": lat, "longitude": lon,
                    "altitude": alt, "position_covariance": [0.0] * 9, "position_covariance_type": 0,
                    "color": _color(k), "metadata": [{"key": "slot", "value": str(m.slot)},
                                                     {"key": "live", "value": str(m.live[k]).lower()}]})
    return out


def scene_update(m: WorldSlot, coverage_radius_m: float, t_ns: int) -> dict[str, Any]:
    """A SceneUpdate of every UAV: a sphere, its coverage disc and a label, in frame `area`."""
    ents = []
    for k, (x, y) in enumerate(zip(m.uav_x_m, m.uav_y_m, strict=True)):
        def at(z: float, x: float = x, y: float = y) -> dict[str, Any]:
            return {"position": {"x": x, "y": y, "z": z}, "orientation": dict(_IDENTITY)}

        d = 2.0 * coverage_radius_m
        ents.append({
            "timestamp": _stamp(t_ns), "frame_id": FRAME, "id": f"uav-{k}", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [{"key": "slot", "value": str(m.slot)},
                                                {"key": "gain", "value": f"{m.gain[k]:.4g}"}],
            "spheres": [{"pose": at(6.0), "size": {"x": 12.0, "y": 12.0, "z": 12.0}, "color": _color(k)},
                        {"pose": at(0.5), "size": {"x": d, "y": d, "z": 0.5}, "color": _color(k, 0.25)}],
            "texts": [{"pose": at(20.0), "billboard": True, "font_size": 14.0, "scale_invariant": True,
                       "color": _color(k), "text": f"UAV {k}"}],
            **{name: [] for name in _PRIMITIVES}})
    return {"deletions": [], "entities": ents}


def grid(m: UrgencyMap, t_ns: int) -> dict[str, Any]:
    """The urgency map as a Grid: cell (i, j) covers [i cell, (i+1) cell) x [j cell, (j+1) cell)."""
    phi = np.frombuffer(m.phi, dtype="<f4").reshape(m.nx, m.ny)
    data = np.ascontiguousarray(phi.T, dtype="<f4").tobytes()  # row-major over y: row j holds every x
    return {"timestamp": _stamp(t_ns), "frame_id": FRAME,
            "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": dict(_IDENTITY)},
            "column_count": m.nx, "cell_size": {"x": m.cell_m, "y": m.cell_m}, "row_stride": 4 * m.nx,
            "cell_stride": 4, "fields": [{"name": "urgency", "offset": 0, "type": 7}],
            "data": base64.b64encode(data).decode("ascii")}
