"""What a phase raises to stop the robot or to ask the executor for a retry."""

__all__ = ["Stop", "Stall", "Latched", "Slip"]


class Stop(Exception):
    """The robot stops: ``cause`` says why."""

    def __init__(self, cause: str, phase: str = ""):
        super().__init__(cause)
        self.cause, self.phase = cause, phase


class Stall(Exception):
    def __init__(self, phase: str, why: str):
        super().__init__(why)
        self.phase, self.why = phase, why


class Latched(Exception):
    """The leaf does not give in the unlatch: the bolt is still in the strike."""

    def __init__(self, phase: str, why: str):
        super().__init__(why)
        self.phase, self.why = phase, why


class Slip(Exception):
    def __init__(self, phase: str):
        super().__init__(phase)
        self.phase = phase
