"""The learner loop's old home: ``sb3_ald.learning.loop`` has it now; these names stay importable here."""

from sb3_ald.learning.loop import LearnerError, LearnerLoop

__all__ = ["LearnerError", "LearnerLoop"]
