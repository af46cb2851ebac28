"""
The base of the harness' callbacks that record a whole RL Zoo train run (``research.harness.suite_record.SuiteRecord``,
:class:`~research.harness.run_record.RunRecord`): what they recorded is written once, at the end of a run that reached
its end.
"""

from stable_baselines3.common.callbacks import BaseCallback


class WholeRunRecord(BaseCallback):
    """
    A callback that writes its record once, at the end of a whole run: RL Zoo calls ``on_training_end`` a second time
    after ``learn`` (and after an interrupted one), and a run stopped before its end writes nothing.
    Subclasses say when a run is whole (``_whole``) and write the record (``_write``).
    """

    def __init__(self) -> None:
        super().__init__()
        self.written = False

    def _whole(self) -> bool:
        """:return: Whether the run reached its end"""
        raise NotImplementedError

    def _write(self) -> None:
        """Write the record of the whole run."""
        raise NotImplementedError

    def _on_training_end(self) -> None:
        if self.written or not self._whole():
            return
        self.written = True
        self._write()
