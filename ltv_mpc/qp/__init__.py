"""The sparse QP of one agent: a fixed CSC pattern built once, values written in place."""

from ltv_mpc.qp.layout import QPLayout, build_layout, polygon_rows

__all__ = ["QPLayout", "build_layout", "polygon_rows"]
