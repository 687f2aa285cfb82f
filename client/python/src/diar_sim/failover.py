"""Failover of resumable sessions: the servers a :class:`~diar_sim.session.PolicySession` may
use (:class:`Targets`) and the loop that moves its episodes to the next one when the current
server becomes UNAVAILABLE (:func:`with_failover`).

A resumable episode carries its whole state in the ``resume_token`` of its latest response, so
any server with the same bundle version and resume key can continue it (ResumeEpisode) and
decide the failed step again, with the same step index and observation, exactly as the lost
server would have.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, TypeVar

from .errors import DiarError, NotFound, Unavailable

if TYPE_CHECKING:
    from .client import DiarClient
    from .session import PolicySession

T = TypeVar("T")

# A server that does not hold the episode (another replica behind the same address, a restart,
# the idle TTL) answers NOT_FOUND with one of these reasons; EndEpisode's "(ended)" is final.
_NOT_HERE = re.compile(r"episode .* not found \((unknown|expired after the idle TTL|ended at shutdown|ended with its stream)\)")


def lost(e: DiarError) -> bool:
    """Whether ``e`` says the episode's server is gone (UNAVAILABLE) or the server reached does
    not hold the episode (NOT_FOUND: unknown, expired, ended at shutdown or with its stream)."""
    return isinstance(e, Unavailable) or (isinstance(e, NotFound) and _NOT_HERE.search(str(e)) is not None)


class Targets:
    """The primary client and the fallbacks (clients or ``host:port`` strings), round robin.

    A string becomes a client of the same settings as the primary (:meth:`DiarClient.with_target`)
    when it is first used; :meth:`close` closes those (they are made again when needed)."""

    def __init__(self, primary: DiarClient, fallbacks: Sequence[DiarClient | str] = ()):
        if isinstance(fallbacks, str):
            fallbacks = [fallbacks]
        self._specs: list[DiarClient | str] = [primary, *fallbacks]
        self._clients: list[DiarClient | None] = [None if isinstance(s, str) else s for s in self._specs]
        self.index = 0

    def __len__(self) -> int:
        return len(self._specs)

    @property
    def names(self) -> list[str]:
        """The targets' ``host:port`` strings, primary first."""
        return [s if isinstance(s, str) else s.target for s in self._specs]

    def client(self, i: int) -> DiarClient:
        c = self._clients[i]
        if c is None:
            c = self._clients[i] = self._clients[0].with_target(self._specs[i])
        return c

    @property
    def current(self) -> DiarClient:
        return self.client(self.index)

    def current_first(self) -> list[int]:
        """One round of indices starting with the current target (which answered NOT_FOUND:
        another server behind the same address), then the others in order."""
        n = len(self._specs)
        return [(self.index + k) % n for k in range(n)]

    def after_current(self) -> list[int]:
        """One round of indices to try after the current target failed: the next ones in
        order, and last the current one again (a server restarted at the same address)."""
        n = len(self._specs)
        return [(self.index + k) % n for k in range(1, n + 1)]

    def close(self) -> None:
        """Closes the clients made from strings."""
        for i, s in enumerate(self._specs):
            c = self._clients[i]
            if isinstance(s, str) and c is not None:
                self._clients[i] = None
                c.close()


def with_failover(session: PolicySession, attempt: Callable[[], T],
                  reattach: Callable[[DiarClient], None]) -> T:
    """``attempt()``; when it raises :class:`Unavailable` and ``session`` is resumable, moves
    to each of the other targets in turn (and last the same one again): ``reattach(client)``
    continues the session's episodes there, then ``attempt()`` runs again on it. A NOT_FOUND
    that says the server reached does not hold the episode (:func:`lost`: another replica behind
    one load-balanced address, say) resumes on the same target first. A target whose reattach
    fails (any :class:`DiarError`), or whose attempt is UNAVAILABLE again, is passed over.
    Raises the first error when every target failed (its ``failover_errors`` lists the others);
    any other error of an attempt is raised as it is."""
    try:
        return attempt()
    except (Unavailable, NotFound) as e:
        if not session.resumable or not lost(e):
            raise
        first = e
    failures: list[DiarError] = []
    order = session.targets.current_first() if isinstance(first, NotFound) else session.targets.after_current()
    for i in order:
        client = session.targets.client(i)
        try:
            reattach(client)
        except DiarError as e:
            failures.append(e)
            continue
        session._switch_to(i)
        try:
            return attempt()
        except Unavailable as e:
            failures.append(e)
    first.failover_errors = failures
    first.add_note(f"failover: no target could continue the episode ({len(failures)} tries: "
                   + "; ".join(str(f) for f in failures) + ")")
    raise first


def resume_all(session: PolicySession, client: DiarClient) -> None:
    """ResumeEpisode of every slot's latest token on ``client``. The slots resumed before a
    failure are left there (not ended: a server refuses to resume an id it ended, and a retried
    ResumeEpisode of a live episode in the token's state is answered as it is), so a later
    round can come back to ``client``; the idle TTL frees them otherwise."""
    for i, token in enumerate(session.resume_tokens):
        if not token:
            raise DiarError(f"slot {i} has no resume token", method="ResumeEpisode")
        r = client.resume_episode(token)
        if r.episode_id != session.episode_ids[i]:
            raise DiarError(f"resumed episode {r.episode_id!r}, expected {session.episode_ids[i]!r}",
                            method="ResumeEpisode")
        session.started[i] = r
        if r.resume_token:
            session.resume_tokens[i] = r.resume_token
