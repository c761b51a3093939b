"""Which messages arrive: a lossy, delayed, rate-limited channel on every directed link.

Each control step every communicating robot broadcasts one message (its position for D-CVT; its
position and all its graph-filter hops for LPAC) to the robots in range. On each directed link
j -> i the message of step s is lost with probability ``packet_loss`` (independently, or in
bursts: Gilbert-Elliott) and otherwise arrives at step s + ``latency_steps``. With a bandwidth
of B floats per step, a message of F floats takes P = ceil(F / B) steps to send: a robot starts
one every P steps and it arrives P - 1 steps later than it would otherwise.

At step t robot i uses, from each robot in range now, the freshest message it has received
that is at most ``timeout_steps`` old; a robot in range from which it holds none is not its
neighbour this step. ``Inbox`` is that choice: a CSR list of senders per receiver and the step
each held message was sent. With no loss, no latency and no bandwidth limit it is the
communication graph itself, every message from step t.

Gilbert-Elliott (the two-state burst model, loss certain in the bad state and none in the good
one): a link goes bad with probability q and recovers with probability r = 1 / L per message it
carries, L the mean burst length in messages (in steps when a message is sent every step);
q = r p / (1 - p) makes the long-run loss rate ``packet_loss``, and a link's first state is
drawn at that rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lpac_physics.comm.graph import Graph

LOSS_MODELS = ("bernoulli", "gilbert-elliott")


@dataclass(frozen=True)
class ChannelParams:
    """The channel's model; the defaults are the paper's perfect channel.

    Attributes:
      packet_loss: probability that one message on one directed link in one step is lost.
      loss_model: "bernoulli" (independent losses) or "gilbert-elliott" (bursts).
      burst_length_steps: gilbert-elliott: mean length of a run of lost messages on a link.
      latency_steps: control steps between sending a message and its arrival.
      bandwidth_floats: floats a robot can send per step; 0 = unlimited.
      timeout_steps: a received message older than this many steps is no longer used.
    """

    packet_loss: float = 0.0
    loss_model: str = "bernoulli"
    burst_length_steps: float = 4.0
    latency_steps: int = 0
    bandwidth_floats: int = 0
    timeout_steps: int = 10

    def __post_init__(self) -> None:
        if not 0.0 <= self.packet_loss <= 1.0:
            raise ValueError(f"packet_loss = {self.packet_loss!r}: give a probability in [0, 1]")
        if self.loss_model not in LOSS_MODELS:
            raise ValueError(f"loss_model = {self.loss_model!r}: use one of {LOSS_MODELS}")
        if self.burst_length_steps < 1.0:
            raise ValueError(
                f"burst_length_steps = {self.burst_length_steps!r}: a burst lasts at least 1 step"
            )
        if self.loss_model == "gilbert-elliott" and 1.0 < self.bad_probability < math.inf:
            raise ValueError(
                f"packet_loss = {self.packet_loss:g} with burst_length_steps = "
                f"{self.burst_length_steps:g} needs a link to go bad more often than every step; "
                f"lengthen the bursts to at least {self.packet_loss / (1 - self.packet_loss):g} "
                "steps or lower the loss"
            )
        if self.latency_steps < 0:
            raise ValueError(f"latency_steps = {self.latency_steps!r}: give 0 or more steps")
        if self.bandwidth_floats < 0:
            raise ValueError(
                f"bandwidth_floats = {self.bandwidth_floats!r}: give 0 (unlimited) or more"
            )
        if self.timeout_steps < self.latency_steps:
            raise ValueError(
                f"timeout_steps = {self.timeout_steps} is below latency_steps = "
                f"{self.latency_steps}: every message would be too old when it arrives; "
                "raise the timeout"
            )

    @property
    def bad_probability(self) -> float:
        """Gilbert-Elliott: probability per use that a good link goes bad (q)."""
        p = self.packet_loss
        return math.inf if p >= 1.0 else p / (1.0 - p) / self.burst_length_steps

    def send_period_steps(self, message_floats: int) -> int:
        """Steps one message of ``message_floats`` floats takes to send (1 when unlimited)."""
        if self.bandwidth_floats == 0 or message_floats == 0:
            return 1
        return max(1, math.ceil(message_floats / self.bandwidth_floats))

    def delay_steps(self, message_floats: int) -> int:
        """Steps from the start of sending a message to its arrival."""
        return self.latency_steps + self.send_period_steps(message_floats) - 1

    @property
    def perfect(self) -> bool:
        """The paper's channel: nothing lost, nothing late, no bandwidth limit, so lossless for
        messages of any size (``Channel.lossless`` asks it for one message size)."""
        return self.packet_loss == 0.0 and self.latency_steps == 0 and self.bandwidth_floats == 0


@dataclass(frozen=True)
class Inbox:
    """What every robot uses from the others at one step.

    Robot i's senders are ``heard.idx[heard.ptr[i]:heard.ptr[i+1]]`` (sorted; a directed graph:
    i may hear j and j not hear i) and ``sent_step`` (aligned with ``heard.idx``) the step at
    which each held message was sent. ``step`` is the step it is for; no message is ever older
    than ``max_age_steps`` (the channel's timeout), so a sender keeps that many past messages.
    """

    step: int
    heard: Graph
    sent_step: np.ndarray
    max_age_steps: int = 0

    @classmethod
    def fresh(cls, step: int, graph: Graph) -> Inbox:
        """The perfect channel: every robot in range, every message from this step."""
        return cls(step, graph, np.full(len(graph.idx), step, dtype=np.int64))

    @property
    def senders(self) -> np.ndarray:
        return self.heard.idx

    @property
    def receivers(self) -> np.ndarray:
        """(E,) the receiving robot of each held message (the CSR row)."""
        return np.repeat(np.arange(self.heard.num_nodes), self.heard.degrees())

    @property
    def age_steps(self) -> np.ndarray:
        return self.step - self.sent_step


@dataclass
class CommCounts:
    """What went over the air in one run.

    ``messages_sent`` counts one message per directed link in range per sending step (a
    broadcast heard by three neighbours is three), ``messages_dropped`` those lost;
    ``floats_sent`` the floats broadcast (each broadcast once, whatever the number of listeners).
    """

    messages_sent: int = 0
    messages_dropped: int = 0
    floats_sent: int = 0

    def to_json(self) -> dict[str, int]:
        return {
            "messages_sent": self.messages_sent,
            "messages_dropped": self.messages_dropped,
            "floats_sent": self.floats_sent,
        }


@dataclass
class Channel:
    """The channel of one run for messages of ``message_floats`` floats among ``num_robots``.

    ``exchange(step, graph)`` is called once per control step, in order; it returns the
    step's ``Inbox``, or None while the channel is lossless (no loss, no latency, a message
    sent within one step).
    """

    params: ChannelParams
    num_robots: int
    message_floats: int
    rng: np.random.Generator
    counts: CommCounts = field(default_factory=CommCounts)

    def __post_init__(self) -> None:
        n = self.num_robots
        p = self.params
        self.period = p.send_period_steps(self.message_floats)
        self.delay = p.delay_steps(self.message_floats)
        self.lossless = p.packet_loss == 0.0 and p.latency_steps == 0 and self.period == 1
        oldest = self.delay + self.period - 1  # the age of a message just before the next
        if oldest > p.timeout_steps:
            raise ValueError(
                f"a {self.message_floats}-float message takes {self.period} steps to send at "
                f"bandwidth_floats = {p.bandwidth_floats}: with latency_steps = "
                f"{p.latency_steps} the one held is up to {oldest} steps old, past "
                f"timeout_steps = {p.timeout_steps}; raise the timeout to {oldest} or the "
                "bandwidth"
            )
        self._held = np.full((n, n), -1, dtype=np.int64)  # [i, j]: sent step of i's freshest from j
        self._bad = np.zeros((n, n), dtype=bool)  # Gilbert-Elliott state of link j -> i
        self._used = np.zeros((n, n), dtype=bool)  # links that have carried a message
        self._pending: list[tuple[int, np.ndarray, np.ndarray, int]] = []
        self._last_step = -1

    def exchange(self, step: int, graph: Graph) -> Inbox | None:
        """The robots broadcast to those in range in ``graph`` (a silent robot has no edges);
        what each holds now. None on a lossless channel: then every robot hears all in range,
        at once (the messages are still counted)."""
        if step <= self._last_step:
            raise ValueError(f"exchange at step {step} after step {self._last_step}")
        self._last_step = step
        n = self.num_robots
        if graph.num_nodes != n:
            raise ValueError(f"graph has {graph.num_nodes} nodes for {n} robots")
        edges = graph.edges()  # (receiver i, sender j)
        if self.lossless:
            self._count(edges)
            return None
        if step % self.period == 0:
            self._send(step, edges[:, 0], edges[:, 1])
        self._deliver(step)
        held = self._held[edges[:, 0], edges[:, 1]]
        use = (held >= 0) & (held >= step - self.params.timeout_steps)
        receivers, senders = edges[use, 0], edges[use, 1]
        ptr = np.concatenate([[0], np.cumsum(np.bincount(receivers, minlength=n))])
        heard = Graph(ptr.astype(np.int64), senders.astype(np.int64))
        return Inbox(step, heard, held[use], self.params.timeout_steps)

    def _count(self, edges: np.ndarray) -> None:
        self.counts.messages_sent += len(edges)
        self.counts.floats_sent += self.message_floats * len(np.unique(edges[:, 1]))

    def _send(self, step: int, receivers: np.ndarray, senders: np.ndarray) -> None:
        p = self.params
        self._count(np.stack([receivers, senders], axis=1))
        if p.packet_loss in (0.0, 1.0):
            lost = np.full(len(receivers), p.packet_loss == 1.0)
        elif p.loss_model == "bernoulli":
            lost = self.rng.random(len(receivers)) < p.packet_loss
        else:
            bad = self._bad[receivers, senders]
            first = ~self._used[receivers, senders]
            u = self.rng.random(len(receivers))
            bad = np.where(bad, u >= 1.0 / p.burst_length_steps, u < p.bad_probability)
            bad[first] = u[first] < p.packet_loss  # a link's first state: the long-run one
            self._bad[receivers, senders] = bad
            self._used[receivers, senders] = True
            lost = bad
        self.counts.messages_dropped += int(lost.sum())
        ok = ~lost
        self._pending.append((step + self.delay, receivers[ok], senders[ok], step))

    def _deliver(self, step: int) -> None:
        keep = []
        for arrival, receivers, senders, sent in self._pending:
            if arrival <= step:
                # messages arrive in the order sent, so a later one replaces an earlier one
                self._held[receivers, senders] = np.maximum(self._held[receivers, senders], sent)
            else:
                keep.append((arrival, receivers, senders, sent))
        self._pending = keep


class MessageLog:
    """Every robot's last ``depth`` broadcasts of ``floats`` values each, so that a receiver
    can read the one it holds (``Inbox.sent_step``): a robot keeps what it sent, the channel
    says which of its messages arrived.

    ``write(step, values)`` records all robots' messages of a step (or ``columns`` of them, for
    messages built in parts); ``read(inbox)`` (E, floats) the held message of every entry of
    ``inbox``, aligned with ``inbox.senders``.
    """

    def __init__(self, num_robots: int, floats: int, depth: int, dtype: type = np.float64) -> None:
        self.depth = int(depth)
        self.buffer = np.zeros((self.depth, num_robots, floats), dtype=dtype)
        self.steps = np.full(self.depth, -1, dtype=np.int64)

    @classmethod
    def for_inbox(cls, inbox: Inbox, num_robots: int, floats: int, dtype: type = np.float64
                  ) -> MessageLog:  # fmt: skip
        """A log deep enough for the messages that ``inbox``'s channel may hand over."""
        return cls(num_robots, floats, inbox.max_age_steps + 1, dtype)

    def write(self, step: int, values: np.ndarray, columns: slice = slice(None)) -> None:
        slot = step % self.depth
        self.steps[slot] = step
        self.buffer[slot, :, columns] = values

    def read(self, inbox: Inbox, columns: slice = slice(None)) -> np.ndarray:
        slots = inbox.sent_step % self.depth
        if not np.array_equal(self.steps[slots], inbox.sent_step):
            raise ValueError(
                f"the log keeps {self.depth} steps, the inbox holds messages up to "
                f"{int(inbox.age_steps.max())} steps old; size it from this channel's inbox"
            )
        return self.buffer[slots, inbox.senders, columns]
