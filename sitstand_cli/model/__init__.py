"""The shared body model: segment parameters, the 4-link skeleton and the 13 Hill muscles."""

from sitstand_cli.model.segments import PRESETS, SegmentParams, de_leva, segment_params, table1

__all__ = ["PRESETS", "SegmentParams", "de_leva", "segment_params", "table1"]
