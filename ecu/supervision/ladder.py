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

_LIMP = Mode.LIMP
_FEEDFORWARD_ONLY = Mode.FEEDFORWARD_ONLY
_HELD = Mode.OBSERVER_HELD
_ACTIVE = Mode.OBSERVER_ACTIVE


class ModeLadder:
    """Pure state machine from :class:`Health` to :class:`Mode`.

    Examples
    --------
    The torque missing for 1, 2 and 5 strokes, then back: down at once, up again after
    ``recover_strokes`` (10) good strokes.

    >>> from ecu.supervision import ModeLadder
    >>> ladder = ModeLadder()
    >>> [ladder.decide(missing, 0, False).name for missing in (0, 1, 2, 5)]
    ['OBSERVER_ACTIVE', 'OBSERVER_HELD', 'OBSERVER_HELD', 'FEEDFORWARD_ONLY']
    >>> [ladder.decide(0, 0, False).name for _ in range(10)][-2:]
    ['FEEDFORWARD_ONLY', 'OBSERVER_ACTIVE']
    """

    def __init__(self, cfg: LadderConfig | None = None, start: Mode = Mode.OBSERVER_ACTIVE) -> None:
        self.cfg = cfg or LadderConfig()
        self.mode = start
        self._good_run = 0

    def allowed(self, h: Health) -> Mode:
        """The best mode this stroke's health allows."""
        return self._allowed(h.torque_missing_strokes, h.request_age, h.spoof_suspected)

    def _allowed(self, torque_missing: int, request_age: int, spoof: bool) -> Mode:
        c = self.cfg
        if request_age >= c.request_limp_after or torque_missing >= c.limp_after:
            return _LIMP
        if torque_missing >= c.feedforward_after or spoof:
            # A suspected second sender: the measurements may be an attacker's, so the
            # observer is not trusted; the feed-forward runs on the last trusted request.
            return _FEEDFORWARD_ONLY
        if torque_missing >= c.held_after:
            return _HELD
        return _ACTIVE

    def update(self, h: Health) -> Mode:
        """Advance one stroke."""
        return self.decide(h.torque_missing_strokes, h.request_age, h.spoof_suspected)

    def decide(self, torque_missing: int, request_age: int, spoof: bool) -> Mode:
        """:meth:`update` with the three fields of :class:`Health` it reads
        (``torque_missing_strokes``, ``request_age``, ``spoof_suspected``): the hot path
        builds no Health."""
        target = self._allowed(torque_missing, request_age, spoof)
        if target >= self.mode:  # worse or equal (larger value = further down the ladder)
            self.mode = target
            self._good_run = 0
            return target
        self._good_run += 1
        if self._good_run >= self.cfg.recover_strokes:
            self.mode = target
            self._good_run = 0
        return self.mode
