"""uaman_control: control laws (no ROS)."""

from uaman_control.law import Law, PaperLaw, clip

__all__ = ['Law', 'PaperLaw', 'clip']
