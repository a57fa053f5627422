"""The daemon's Zenoh session: pose and status publishers, liveliness, queryables.

- One declared publisher per pose key (and one for the status), congestion
  control DROP so a slow subscriber never holds the estimator up, `express`
  as configured. They are zenoh.ext advanced publishers with a one-sample
  cache and publisher detection: an advanced subscriber with history (as
  `hybridd echo` declares) gets the latest pose of every key the moment it
  joins, even between two publications.
- For plain subscribers and `z_get` tools, a queryable on
  `<prefix>/<site>/*/*/pose` answers the latest pose of each matching key,
  and one on `<prefix>/<site>/state` the whole current state. With cameras
  configured or components' histories kept, one on
  `<prefix>/<site>/*/*/pose_at` answers a camera's or a component's pose at
  the instant in the query's parameters (or an error reply).
- Liveliness tokens for the daemon, for as long as the session lives, and
  for each object and component as long as it is published: a reload that
  adds or removes objects declares and undeclares theirs with their
  publishers (`declare`, `undeclare`).
- With `[output.ros2] enabled`, one more declared publisher per component
  for its `geometry_msgs/msg/PoseStamped` copy (hybridd.output.ros2): a
  plain publisher (no cache: rmw_zenoh's own publishers cache only for
  TRANSIENT_LOCAL), DROP, `express` as configured, and, in the rmw_zenoh
  style, rmw_zenoh's attachment on every put and its graph liveliness
  tokens (a node and one publisher per topic) for `ros2 topic list`; with
  `tf` one more for /tf, which every pose is also put on as a transform.

Threads: opening, declaring and closing run in daemon threads
(`in_thread`). A put on a declared publisher with DROP does not wait for
the network (it queues the message, or drops it after Zenoh's
`wait_before_drop`, 1 ms by default), so puts run on the event loop, which
saves the hand-over to a thread on every pose. Queries are received on
Zenoh channel handlers by two daemon threads (no Python callbacks run on
Zenoh's threads, so nothing can hang interpreter exit); each asks the loop
for the answer (`call_soon_threadsafe`) and replies from its own thread.
The session is closed on every exit path, under a time-out.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh
import zenoh.ext as zext

from hybridd.config.model import Ros2
from hybridd.output.keys import Keys
from hybridd.output.payload import Encoding
from hybridd.output.ros2 import (
    TF_DDS_TYPE_NAME,
    TF_TOPIC,
    TF_TYPE_HASH,
    Ros2Keys,
    attachment,
    gid_of,
    node_token,
    publisher_token,
)
from hybridd.output.threads import in_thread

log = logging.getLogger("hybridd.output")

JSON = zenoh.Encoding.APPLICATION_JSON
POSE_BINARY = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("hybridd.pose.v1")


@dataclass(slots=True)
class OutputStats:
    published: int = 0
    put_errors: int = 0
    status_published: int = 0
    queries: int = 0
    query_errors: int = 0
    ros2_published: int = 0
    tf_published: int = 0

    def as_dict(self) -> dict[str, int]:
        return {
            "published": self.published,
            "put_errors": self.put_errors,
            "status_published": self.status_published,
            "queries": self.queries,
            "query_errors": self.query_errors,
            "ros2_published": self.ros2_published,
            "tf_published": self.tf_published,
        }


@dataclass(slots=True)
class _Declared:
    session: zenoh.Session
    status: zext.AdvancedPublisher
    tokens: list[zenoh.LivelinessToken]  # the daemon's (and the ROS 2 node's and /tf's)
    poses: dict[tuple[str, str], zext.AdvancedPublisher] = field(default_factory=dict)
    # each object's liveliness token, and each (object, component)'s
    object_tokens: dict[str, zenoh.LivelinessToken] = field(default_factory=dict)
    component_tokens: dict[tuple[str, str], zenoh.LivelinessToken] = field(default_factory=dict)
    queryables: list[zenoh.Queryable] = field(default_factory=list)
    # (object, component) -> the PoseStamped publisher and its GID (rmw_zenoh style), and
    # its rmw_zenoh graph token
    ros2: dict[tuple[str, str], tuple[zenoh.Publisher, bytes]] = field(default_factory=dict)
    ros2_tokens: dict[tuple[str, str], zenoh.LivelinessToken] = field(default_factory=dict)
    tf: tuple[zenoh.Publisher, bytes] | None = None  # /tf's publisher and GID
    next_entity: int = 1  # the next rmw_zenoh publisher entity number


# the loop-side answers the query threads ask for
StateAnswer = Callable[[], bytes]
PoseAnswer = Callable[[str], list[tuple[str, bytes]]]  # query key -> [(key, payload)]
# (query key, parameters) -> [(key, payload, ok)]; not ok: an error reply (JSON)
PoseAtAnswer = Callable[[str, dict[str, str]], list[tuple[str, bytes, bool]]]


def zid_of(session: zenoh.Session) -> str:
    return str(session.info.zid())


class ZenohOutput:
    """Open with `await open()`, publish from the loop, `await close()` on every path."""

    def __init__(
        self,
        keys: Keys,
        components: Sequence[tuple[str, str]],  # (object, component)
        encoding: Encoding,
        express: bool,
        conf: zenoh.Config,
        ros2: Ros2 | None = None,
    ) -> None:
        """`ros2`: the [output.ros2] table; its publishers are declared if it is enabled."""
        self.keys = keys
        self.components = list(components)
        self.encoding: Encoding = encoding
        self.express = express
        self.conf = conf
        self.ros2 = ros2 if ros2 is not None and ros2.enabled else None
        self.ros2_keys = (
            Ros2Keys(self.ros2.style, self.ros2.domain_id, self.ros2.topic_prefix)
            if self.ros2
            else None
        )
        self.stats = OutputStats()
        self._tf_seq = 0  # /tf's last sequence number (rmw_zenoh counts from 1)
        self._d: _Declared | None = None
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------ life cycle

    def _advanced(self, session: zenoh.Session, key: str, encoding: zenoh.Encoding):
        return zext.declare_advanced_publisher(
            session,
            key,
            encoding=encoding,
            congestion_control=zenoh.CongestionControl.DROP,
            express=self.express,
            cache=zext.CacheConfig(1),
            # sequence numbers: without them an AdvancedSubscriber orders and drops
            # samples per session by time stamp, and one on a wildcard (`hybridd
            # echo`) lost poses our sibling publishers put back to back, history
            # and live (tests/test_output_wildcard_subscriber.py)
            sample_miss_detection=zext.MissDetectionConfig(),
            publisher_detection=True,
        )

    def _ros2_publisher(self, session: zenoh.Session, key: str) -> tuple[zenoh.Publisher, bytes]:
        pub = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.DROP, express=self.express
        )
        return pub, gid_of(zid_of(session), key)

    def _open_sync(self) -> _Declared:
        session = zenoh.open(self.conf)
        try:
            status = self._advanced(session, self.keys.status, JSON)
            liveliness = session.liveliness()
            d = _Declared(session, status, [liveliness.declare_token(self.keys.alive("daemon"))])
            r, ros2_keys = self.ros2, self.ros2_keys
            graph = ros2_keys is not None and ros2_keys.with_attachment  # rmw_zenoh's graph
            if graph:
                assert r is not None
                d.tokens.append(
                    liveliness.declare_token(node_token(r.domain_id, zid_of(session), r.node_name))
                )
            self._declare_sync(d, self.components)  # their ROS 2 publishers: entities 1, 2, ...
            if r is not None and ros2_keys is not None and r.tf:  # /tf's after them
                d.tf = self._ros2_publisher(session, ros2_keys.tf_key)
                if graph:
                    k = publisher_token(r.domain_id, zid_of(session), r.node_name,
                                        d.next_entity, TF_TOPIC, TF_DDS_TYPE_NAME,
                                        TF_TYPE_HASH)  # fmt: skip
                    d.tokens.append(liveliness.declare_token(k))
                    d.next_entity += 1
            return d
        except BaseException:
            session.close()
            raise

    def _declare_sync(self, d: _Declared, components: Sequence[tuple[str, str]]) -> None:
        """Publishers and liveliness tokens for `components` (and their objects' tokens)."""
        enc = JSON if self.encoding == "json" else POSE_BINARY
        liveliness = d.session.liveliness()
        for o, c in components:
            d.poses[(o, c)] = self._advanced(d.session, self.keys.pose(o, c), enc)
        for o in dict.fromkeys(o for o, _ in components):
            if o not in d.object_tokens:
                d.object_tokens[o] = liveliness.declare_token(self.keys.alive(o))
        for o, c in components:
            d.component_tokens[(o, c)] = liveliness.declare_token(self.keys.alive(o, c))
        if self.ros2_keys is None:
            return
        r = self.ros2
        assert r is not None
        for o, c in components:
            d.ros2[(o, c)] = self._ros2_publisher(d.session, self.ros2_keys.key(o, c))
            if self.ros2_keys.with_attachment:
                k = publisher_token(r.domain_id, zid_of(d.session), r.node_name,
                                    d.next_entity, self.ros2_keys.topic(o, c))  # fmt: skip
                d.ros2_tokens[(o, c)] = liveliness.declare_token(k)
                d.next_entity += 1

    def _undeclare_sync(self, d: _Declared, components: Sequence[tuple[str, str]]) -> None:
        """Undeclare `components`' publishers and tokens, and the tokens of the objects left
        with no component."""
        for oc in components:
            ros2 = d.ros2.pop(oc, None)
            declared = (d.poses.pop(oc, None), d.component_tokens.pop(oc, None),
                        d.ros2_tokens.pop(oc, None), ros2[0] if ros2 else None)  # fmt: skip
            for entity in declared:
                if entity is not None:
                    entity.undeclare()
        left = {o for o, _ in d.poses}
        for o in [o for o in d.object_tokens if o not in left]:
            d.object_tokens.pop(o).undeclare()

    async def declare(self, components: Sequence[tuple[str, str]], timeout_s: float = 5.0) -> None:
        """Publish `components` from now on (a reload added objects): their publishers and
        liveliness tokens, declared in a thread."""
        d = self._d
        assert d is not None
        lock, given_up, done = threading.Lock(), [False], [False]

        def declare() -> None:
            try:
                self._declare_sync(d, components)
            finally:
                with lock:
                    done[0] = True
                    late = given_up[0]
                if late:  # the caller gave up waiting: nothing may stay declared
                    self._undeclare_sync(d, components)

        try:
            await in_thread(declare, timeout_s, "hybridd-declare")
        except BaseException:  # timed out (the thread runs on), cancelled, or failed
            with lock:
                given_up[0] = True
                finished = done[0]
            if finished:  # it ended as the wait did: undeclared here
                await in_thread(lambda: self._undeclare_sync(d, components), timeout_s,
                                "hybridd-undeclare")  # fmt: skip
            raise
        self.components += [oc for oc in components if oc not in self.components]

    async def undeclare(
        self, components: Sequence[tuple[str, str]], timeout_s: float = 5.0
    ) -> None:
        """Publish `components` no more (a reload removed objects): their tokens go, so their
        consumers see them leave."""
        d = self._d
        assert d is not None
        gone = set(components)
        self.components = [oc for oc in self.components if oc not in gone]
        await in_thread(lambda: self._undeclare_sync(d, components), timeout_s,
                        "hybridd-undeclare")  # fmt: skip

    async def open(self, timeout_s: float = 10.0) -> None:
        self._d = await in_thread(self._open_sync, timeout_s, "hybridd-zenoh-open")

    async def close(self, timeout_s: float = 0.5) -> bool:
        """Close the session (tokens, publishers, queryables with it); False on time-out."""
        d, self._d = self._d, None
        if d is None:
            return True
        try:
            await in_thread(d.session.close, timeout_s, "hybridd-zenoh-close")
        except TimeoutError:
            log.warning("the Zenoh session did not close within %.1f s", timeout_s)
            return False
        except Exception as exc:  # closing must not fail the shutdown
            log.warning("closing the Zenoh session: %s", exc)
        return True

    @property
    def is_open(self) -> bool:
        return self._d is not None

    # ------------------------------------------------------------ publishing (loop)

    def put_pose(self, obj: str, component: str, payload: bytes) -> None:
        d = self._d
        if d is None:
            return
        pub = d.poses.get((obj, component))
        if pub is None:
            return
        try:
            pub.put(payload)
            self.stats.published += 1
        except zenoh.ZError as exc:
            self.stats.put_errors += 1
            log.debug("put %s/%s: %s", obj, component, exc)

    def put_ros2(self, obj: str, component: str, cdr: bytes, seq: int) -> None:
        """Put a component's PoseStamped CDR; `seq` is its ROS sequence number (from 1).

        In the rmw_zenoh style the sample carries rmw_zenoh's attachment, its
        source timestamp the publication time on the system clock, as
        rmw_zenoh stamps it; without one an rmw_zenoh subscriber drops it.
        """
        d = self._d
        if d is None or self.ros2_keys is None:
            return
        entry = d.ros2.get((obj, component))
        if entry is None:
            return
        pub, gid = entry
        try:
            if self.ros2_keys.with_attachment:
                pub.put(cdr, attachment=attachment(seq, time.time_ns(), gid))
            else:
                pub.put(cdr)
            self.stats.ros2_published += 1
        except zenoh.ZError as exc:
            self.stats.put_errors += 1
            log.debug("put ROS 2 %s/%s: %s", obj, component, exc)

    def put_tf(self, cdr: bytes) -> None:
        """Put a TFMessage's CDR on /tf (its own sequence numbers, as one publisher)."""
        d = self._d
        if d is None or d.tf is None or self.ros2_keys is None:
            return
        pub, gid = d.tf
        self._tf_seq += 1
        try:
            if self.ros2_keys.with_attachment:
                pub.put(cdr, attachment=attachment(self._tf_seq, time.time_ns(), gid))
            else:
                pub.put(cdr)
            self.stats.tf_published += 1
        except zenoh.ZError as exc:
            self.stats.put_errors += 1
            log.debug("put /tf: %s", exc)

    def put_status(self, payload: bytes) -> None:
        d = self._d
        if d is None:
            return
        try:
            d.status.put(payload)
            self.stats.status_published += 1
        except zenoh.ZError as exc:
            self.stats.put_errors += 1
            log.debug("put status: %s", exc)

    # ------------------------------------------------------------ queries (threads)

    async def serve(
        self,
        state: StateAnswer,
        poses: PoseAnswer,
        pose_at: PoseAtAnswer | None = None,
        timeout_s: float = 5.0,
    ) -> None:
        """Declare the queryables and start the threads that answer them (`pose_at`: the
        pose_at queryable, declared only if given)."""
        d = self._d
        assert d is not None
        loop = asyncio.get_running_loop()

        def declare() -> list[zenoh.Queryable]:
            keys = [self.keys.state, self.keys.poses]
            keys += [self.keys.poses_at] if pose_at is not None else []
            return [d.session.declare_queryable(k) for k in keys]

        queryables = await in_thread(declare, timeout_s, "hybridd-zenoh-declare")
        d.queryables += queryables
        state_q, pose_q = queryables[:2]
        pose_encoding = JSON if self.encoding == "json" else POSE_BINARY

        def ask(fn: Callable[[], object]) -> object:
            fut: concurrent.futures.Future[object] = concurrent.futures.Future()

            def run() -> None:
                try:
                    fut.set_result(fn())
                except BaseException as exc:
                    fut.set_exception(exc)

            loop.call_soon_threadsafe(run)
            return fut.result(timeout=2.0)

        def answer_state(q: zenoh.Query) -> None:
            q.reply(self.keys.state, ask(state), encoding=JSON)  # type: ignore[arg-type]

        def answer_poses(q: zenoh.Query) -> None:
            key = str(q.key_expr)
            replies = ask(lambda: poses(key))
            for k, payload in replies:  # type: ignore[attr-defined]
                q.reply(k, payload, encoding=pose_encoding)

        def answer_pose_at(q: zenoh.Query) -> None:
            assert pose_at is not None
            key, parameters = str(q.key_expr), dict(q.parameters)
            replies = ask(lambda: pose_at(key, parameters))
            for k, payload, ok in replies:  # type: ignore[attr-defined]
                if ok:
                    q.reply(k, payload, encoding=pose_encoding)
                else:
                    q.reply_err(payload, encoding=JSON)

        served = [
            (state_q, answer_state, "hybridd-query-state"),
            (pose_q, answer_poses, "hybridd-query-poses"),
        ]
        if pose_at is not None:
            served.append((queryables[2], answer_pose_at, "hybridd-query-pose-at"))
        for queryable, answer, name in served:
            t = threading.Thread(
                target=self._serve_forever, args=(queryable, answer), name=name, daemon=True
            )
            t.start()
            self._threads.append(t)

    def _serve_forever(
        self, queryable: zenoh.Queryable, answer: Callable[[zenoh.Query], None]
    ) -> None:
        while True:
            try:
                query = queryable.recv()
            except zenoh.ZError:  # the channel closed with the session
                return
            except Exception:
                return
            self.stats.queries += 1
            try:
                with query:  # leaving the block finalises the replies
                    answer(query)
            except RuntimeError:  # the loop is gone: shutting down
                return
            except Exception as exc:
                self.stats.query_errors += 1
                log.warning("answering %s: %s", query.key_expr, exc)
