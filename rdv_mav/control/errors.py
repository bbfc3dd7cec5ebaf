"""Exceptions of the controller core."""


class ClassConditionError(ValueError):
    """A parameter set violates a condition of class CC, TDC or RC.

    The message names the condition and, where it applies, the vehicle (1-based id).
    """
