"""The mode ladder: health picks the mode, each step debounced in strokes.

    observer active → observer held → feed-forward only → limp

Degrading follows the health at once (the thresholds below are themselves counts of
consecutive bad strokes); improving waits for ``recover_strokes`` consecutive strokes that
allow a better mode, then goes to the best mode the last stroke allows. The controller
makes every change bumpless.
"""

from __future__ import annotations

from ecu.config import LadderConfig
from ecu.control import Mode
from ecu.supervision.supervisor import Health


class ModeLadder:
    """Pure state machine from :class:`Health` to :class:`Mode`.

    Examples
    --------
    The torque missing for 1, 2 and 5 strokes, then back: down at once, up again after
    ``recover_strokes`` (10) good strokes.

    >>> from ecu.supervision import FaultFlag, Health, ModeLadder
    >>> def health(missing: int) -> Health:
    ...     return Health(0, missing == 0, True, True, missing, 0, FaultFlag.NONE)
    >>> ladder = ModeLadder()
    >>> [ladder.update(health(missing)).name for missing in (0, 1, 2, 5)]
    ['OBSERVER_ACTIVE', 'OBSERVER_HELD', 'OBSERVER_HELD', 'FEEDFORWARD_ONLY']
    >>> [ladder.update(health(0)).name for _ in range(10)][-2:]
    ['FEEDFORWARD_ONLY', 'OBSERVER_ACTIVE']
    """

    def __init__(self, cfg: LadderConfig | None = None, start: Mode = Mode.OBSERVER_ACTIVE) -> None:
        self.cfg = cfg or LadderConfig()
        self.mode = start
        self._good_run = 0

    def allowed(self, h: Health) -> Mode:
        """The best mode this stroke's health allows."""
        c = self.cfg
        missing = h.torque_missing_strokes
        if h.request_age >= c.request_limp_after or missing >= c.limp_after:
            return Mode.LIMP
        if missing >= c.feedforward_after or h.spoof_suspected:
            # A suspected second sender: the measurements may be an attacker's, so the
            # observer is not trusted; the feed-forward runs on the last trusted request.
            return Mode.FEEDFORWARD_ONLY
        if missing >= c.held_after:
            return Mode.OBSERVER_HELD
        return Mode.OBSERVER_ACTIVE

    def update(self, h: Health) -> Mode:
        """Advance one stroke."""
        target = self.allowed(h)
        if target >= self.mode:  # worse or equal (larger value = further down the ladder)
            self.mode = target
            self._good_run = 0
            return target
        self._good_run += 1
        if self._good_run >= self.cfg.recover_strokes:
            self.mode = target
            self._good_run = 0
        return self.mode
