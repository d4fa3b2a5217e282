"""uaman_control: control laws behind one interface (no ROS)."""

from __future__ import annotations

from uaman_control.law import Law, PaperLaw, clip
from uaman_control.registry import GAIN_LAWS, LAW_KEYS, LAWS, LawSpec, make_law
from uaman_control.tvlqr import TVLQR, TVLQRSMC

__all__ = ['GAIN_LAWS', 'LAWS', 'LAW_KEYS', 'Law', 'LawSpec', 'PaperLaw', 'TVLQR', 'TVLQRSMC', 'clip',
           'make_law']
