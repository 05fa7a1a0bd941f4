"""The analytic teacher (seed 004, section 4.4.1) and its parameter space."""

from racer.teacher.controller import Teacher
from racer.teacher.params import SPACE, TeacherParams

__all__ = ["SPACE", "Teacher", "TeacherParams"]
