"""The controller is the clock: the generator's cycle phase-locked to the controller's replies (pure, no I/O).

Notation. The controller's cycle has period T_c and boundaries B_j; at B_j it takes the latest packet that
arrived in ``(B_{j-1}, B_j]`` and answers it ``L`` whole cycles later (L = 0 on a controller that answers at
its next boundary; up to 2 with a slow controller or network). The PC wakes at deadlines D_k (its own
CLOCK_MONOTONIC), reads the replies that arrived, computes and sends one packet. Two things can go wrong:

* the send straddles a boundary: two packets in one controller cycle (the first is never executed) and a
  cycle with none (the arm holds for a cycle). With the PC's and the controller's quartz 0.2 % apart the
  phase walks a whole cycle every 500 cycles (3.6 s), so a free-running PC does this every few seconds;
* a reply is paired with the wrong packet, so that the arm's feedback is compared with the wrong command.

The lock. A reply arrives at ``a = B_j + L T_c + eps`` (eps: the controller's and the network's latency, small
and steady), so the arrivals carry the controller's phase modulo T_c. The loop wants its wake-up ``phi`` of a
cycle after that phase (``SEND_PHASE``: early, so that a wake-up or a send late by up to ``(1 - phi) T``, less
the latency eps that the PC cannot see, still lands in the same controller cycle; a reply later than
``phi T`` is read a cycle later, paired all the same).
The phase error of cycle k, from the newest arrival a before D_k, is

    e_k = wrap(a + phi T - D_k)          (wrapped into [-T/2, T/2))

and a type-2 loop (proportional and integral) moves the deadlines and learns the period:

    T_{k+1} = T_k + K_i e'_k,    D_{k+1} = D_k + T_{k+1} + K_p e'_k

so that a constant drift leaves no steady phase error. A reply can come late (a busy network, a controller
or simulator that answers late) but never before its boundary, so a late arrival is weighed less:
``e' = e`` for an early one, ``LATE_WEIGHT e`` for a late one; the lock follows the earliest arrivals, the
boundary's. Far from lock (``|e| > ACQUIRE`` T for ``ACQUIRE_CYCLES`` replies in a row, or on the first ones
of a session) the deadline jumps onto the phase, always later (a longer interval: an empty controller cycle
at worst, never two packets in one), and the loop reports ``locked`` once the error stayed within ``LOCKED``
T for a while.

Echo. A controller (or a simulator) that answers each packet at once, on the PC's clock, sends its reply
``a - s`` ~ the round trip after our send s: the arrivals then carry the PC's own phase, and locking onto them
would chase its own tail. When most recent replies come back within ``ECHO`` T of their send, the loop runs
free on its own clock at the nominal period (``mode == "echo"``).

Pairing. A reply answers the newest packet sent before the boundary it was taken at, ``b - L T`` with ``b``
its arrival's boundary: once locked, the arrival the lock predicts (the one nearest to the reply's own), so
that a reply delayed by jitter is still paired by its boundary; before, the arrival itself. A guard
``g = GUARD T`` allows for the controller's own latency between its boundary and its reply. With an echoing
controller the reply answers the newest packet sent before it (it follows its packet by the round trip).
L is measured at the session's start from a NULL's round trip (``start(sent, arrived)``): the UDP driver's
second NULL, sent half a cycle after the first reply, whose round trip is L + 1/2 cycles.
"""

from __future__ import annotations

SEND_PHASE = 0.15
"""Fraction of a controller cycle after a reply's arrival at which the loop wakes (phi). Small, because the
boundary lies before the arrival by the controller's and the network's latency, which the PC cannot see
(a loaded simulator answers milliseconds late): the packet then still has most of a cycle before the next
boundary. A reply later than phi T is read in the next cycle, paired all the same."""
GAIN_PHASE = 0.1
"""K_p: fraction of the phase error corrected per cycle."""
GAIN_PERIOD = 0.004
"""K_i: fraction of the phase error added to the period per cycle (a loop damped with K_p = 0.1)."""
ACQUIRE = 0.25
"""|e| beyond this fraction of a cycle for ACQUIRE_CYCLES replies in a row: jump onto the phase."""
ACQUIRE_CYCLES = 6
LATE_WEIGHT = 0.25
"""Weight of a late arrival's phase error (a reply is never early, but may be late)."""
LOCKED = 0.05
"""|e| within this fraction of a cycle for LOCK_CYCLES cycles in a row: locked."""
LOCK_CYCLES = 20
ECHO = 0.15
"""A reply back within this fraction of a cycle after its packet is an echo (the PC's clock)."""
ECHO_WINDOW = 16
"""Replies over which echoes are counted; the loop runs free when more than three quarters are."""
GUARD = 0.05
"""Pairing guard g, fraction of a cycle: the controller's latency from its boundary to its reply."""
PERIOD_RANGE = 0.005
"""The learnt period stays within this fraction of the nominal one (a controller's quartz is never 0.5 % off;
under a heavy load the jittered arrivals must not walk the estimate away)."""
LATE_SEND = 0.1
"""A packet sent later than this fraction of a cycle before the boundary it is meant for counts as late: the
boundary lies before the arrival the lock sees by the controller's latency (a false alarm costs one empty
cycle, a missed one a double and an empty)."""
_SENDS = 16


class CycleLock:
    """The loop's deadlines, locked to the controller's replies (see the module docstring).

    ``period_ns``: the nominal cycle. Call ``start`` once a session opens, ``sent`` for every packet,
    ``arrived`` for every new reply (its arrival time, same clock as the deadlines), then ``advance`` once a
    cycle for the next deadline. Plain integers and floats, no allocation per cycle.
    """

    def __init__(self, period_ns: int) -> None:
        self.nominal_ns = int(period_ns)
        self.period_ns = float(period_ns)
        self._sent = [0] * _SENDS  # send times, a ring indexed by the packet count
        self.count = 0  # packets sent
        self.delay_cycles = 0  # L
        self._arrival = 0  # the newest reply's arrival not yet used by advance
        self._fresh = False
        self._echoes = [False] * ECHO_WINDOW
        self._echo_i = 0
        self._echo_n = 0  # replies in the window
        self._echo_sum = 0  # echoes among them
        self._first_echo = False
        self.mode = "free"  # "free" (no reply yet), "echo", "acquiring", "locked"
        self._in_lock = 0
        self._far = 0  # replies in a row far off the phase
        self.error_ns = 0.0  # the last phase error
        self.jumps = 0
        self._expected = 0.0  # the arrival the lock expects before the next deadline (locked)

    @property
    def locked(self) -> bool:
        return self.mode == "locked"

    def start(self, sent_ns: int, arrived_ns: int) -> None:
        """A session opened: its first NULL left at ``sent_ns`` and was answered at ``arrived_ns``."""
        rtt = max(0, arrived_ns - sent_ns)
        self.delay_cycles = min(2, int(rtt // self.nominal_ns))
        self._first_echo = rtt < ECHO * self.nominal_ns  # what the replies are until there are enough
        self.period_ns = float(self.nominal_ns)
        self._echo_n = self._echo_i = self._echo_sum = 0
        self._echoes = [False] * ECHO_WINDOW
        self._in_lock = 0
        self.mode = "free"
        self._arrival = arrived_ns
        self._fresh = True

    def sent(self, t_ns: int) -> None:
        """A packet left at ``t_ns``."""
        self._sent[self.count % _SENDS] = t_ns
        self.count += 1

    def arrived(self, t_ns: int) -> int:
        """A reply arrived at ``t_ns``; returns its age: how many packets were sent after the one it answers
        (0: it answers the newest). Counts echoes for the mode."""
        count, sent = self.count, self._sent
        if count == 0:
            return 0
        newest = sent[(count - 1) % _SENDS]
        echo = 0 <= t_ns - newest < ECHO * self.nominal_ns
        i = self._echo_i
        self._echo_sum += echo - self._echoes[i]
        self._echoes[i] = echo
        self._echo_i = (i + 1) % ECHO_WINDOW
        if self._echo_n < ECHO_WINDOW:
            self._echo_n += 1
        if t_ns > self._arrival:
            self._arrival = t_ns
            self._fresh = True
        # an echo answers the packet just before it; a clocked reply the one taken L cycles before it came
        if self.echoing:
            bound = float(t_ns)
        else:
            period = self.period_ns
            ref = float(t_ns)
            if self.mode == "locked":  # the boundary the lock knows, not the reply's own jitter
                ref = self._expected + round((t_ns - self._expected) / period) * period
            bound = ref - (self.delay_cycles + GUARD) * period
        age = 0
        while age < min(count, _SENDS) - 1 and sent[(count - 1 - age) % _SENDS] >= bound:
            age += 1
        return age

    @property
    def echoing(self) -> bool:
        n = self._echo_n
        return self._first_echo if n < 4 else 4 * self._echo_sum > 3 * n

    def late_send(self, t_ns: int) -> bool:
        """Whether a packet sent at ``t_ns`` missed the boundary it was meant for (the loop was descheduled
        between waking and sending): it lands in the controller's next cycle, so the next deadline must move
        on by a cycle (``skip``), or the next packet would land in the same cycle and overwrite it."""
        return self.mode in ("acquiring", "locked") and t_ns >= self._expected - LATE_SEND * self.period_ns

    def skip(self) -> None:
        """The next deadline moves on by one cycle (after a late send)."""
        self._expected += self.period_ns

    def advance(self, deadline_ns: int) -> int:
        """The deadline after ``deadline_ns`` (the one just woken at)."""
        nxt = self._next(deadline_ns)
        self._expected = nxt - SEND_PHASE * self.period_ns  # the boundary this cycle's packet is meant for
        return nxt

    def _next(self, deadline_ns: int) -> int:
        nominal = self.nominal_ns
        if not self._fresh or self._echo_n < 4:  # no new reply, or too few to tell an echo from a clock
            return deadline_ns + round(self.period_ns)
        self._fresh = False
        if self.echoing:
            self.mode = "echo"
            self.period_ns = float(nominal)
            self.error_ns = 0.0
            return deadline_ns + nominal
        period = self.period_ns
        e = (self._arrival + SEND_PHASE * period - deadline_ns) % period
        if e >= period / 2:
            e -= period
        self.error_ns = e
        if abs(e) > ACQUIRE * period:
            self._far += 1
            if self.mode in ("free", "echo") or self._far >= ACQUIRE_CYCLES:
                self.mode = "acquiring"
                self._in_lock = 0
                self._far = 0
                self.jumps += 1
                return deadline_ns + round(period + (e if e > 0 else e + period))
            return deadline_ns + round(period)  # one far-off reply: a late one, most likely
        self._far = 0
        if e > 0:
            e *= LATE_WEIGHT
        period += GAIN_PERIOD * e
        lo, hi = nominal * (1 - PERIOD_RANGE), nominal * (1 + PERIOD_RANGE)
        self.period_ns = period = lo if period < lo else hi if period > hi else period
        if abs(e) <= LOCKED * period:
            self._in_lock += 1
            if self._in_lock >= LOCK_CYCLES:
                self.mode = "locked"
        else:
            self._in_lock = 0
            if self.mode != "locked" or abs(e) > 2 * LOCKED * period:
                self.mode = "acquiring"
        return deadline_ns + round(period + GAIN_PHASE * e)
