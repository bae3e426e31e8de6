"""The errors raised for demonstration files that cannot be read."""

from typing import Any, Tuple


class DemonstrationFileError(ValueError):
    """
    A demonstrations file or folder that cannot be read: truncated, corrupt, missing an entry, or inconsistent.
    The message starts with the path.

    :param path: The file or folder.
    :param problem: What is wrong with it, and the fix where there is one.
    """

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem

    def __reduce__(self) -> Tuple[Any, Tuple[str, str]]:
        # rebuilt from (path, problem), not from the message: errors cross process pools (the benchmarks) intact
        return type(self), (self.path, self.problem)


class PickleRequiredError(DemonstrationFileError):
    """
    A demonstrations file that can only be read by unpickling (or jsonpickle-decoding) some of it. Unpickling runs
    whatever code the file holds, so such a file is refused unless ``load_demonstrations(..., trust_pickle=True)``.
    """
