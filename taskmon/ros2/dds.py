"""Cyclone DDS plumbing shared by ``taskmon live`` and ``taskmon replay``: participants, readers, writers.

ROS 2 nodes are DDS participants; a topic ``/joint_states`` of type
``sensor_msgs/msg/JointState`` is the DDS topic ``rt/joint_states`` of type
``sensor_msgs::msg::dds_::JointState_`` in the same domain (``ROS_DOMAIN_ID``).
Which network interface and peers DDS uses comes from Cyclone's own
configuration, the ``CYCLONEDDS_URI`` environment variable;
:func:`loopback_config` is one that keeps everything on this machine (the
tests and the copy-paste example of docs/ros2.md use it).

QoS follows ROS 2's profiles: ``reliable=True`` is the default profile
(reliable, keep last, volatile), ``reliable=False`` the sensor-data profile
(best effort); a best-effort reader hears both kinds of publishers, a
reliable reader only reliable ones.
"""

from __future__ import annotations

import os
import time
from typing import Any

from taskmon.errors import TaskmonError


def require_cyclonedds() -> None:
    """Raise a clear error when the optional ``cyclonedds`` package is missing."""
    try:
        import cyclonedds.domain  # noqa: F401
    except ImportError:
        raise TaskmonError("live monitoring over ROS 2 needs the optional 'cyclonedds' package: "
                           "pip install 'taskmon[ros2]'") from None


def loopback_config(interface: str = "lo", peer: str = "127.0.0.1") -> str:
    """A CYCLONEDDS_URI value for one machine: one interface, no multicast, ``peer`` as the unicast peer."""
    return ("<CycloneDDS><Domain id=\"any\"><General><Interfaces>"
            f"<NetworkInterface name=\"{interface}\"/></Interfaces><AllowMulticast>false</AllowMulticast>"
            "</General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
            "<MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>"
            f"<Peers><Peer address=\"{peer}\"/></Peers></Discovery></Domain></CycloneDDS>")


def domain_id(value: int | None) -> int:
    """The DDS domain: ``value``, else ``ROS_DOMAIN_ID``, else 0 (ROS 2's rule); checked to be 0-232."""
    if value is None:
        raw = os.environ.get("ROS_DOMAIN_ID", "0") or "0"
        try:
            value = int(raw)
        except ValueError:
            raise TaskmonError(f"ROS_DOMAIN_ID: expected an integer 0-232, got {raw!r}") from None
    if not 0 <= value <= 232:
        raise TaskmonError(f"--domain: expected a DDS domain id 0-232, got {value}")
    return value


def qos(reliable: bool, depth: int) -> Any:
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    reliability = Policy.Reliability.Reliable(duration(seconds=1)) if reliable else Policy.Reliability.BestEffort
    return Qos(reliability, Policy.History.KeepLast(depth), Policy.Durability.Volatile)


class Participant:
    """One DDS participant with the readers and writers of a node (topics are created once per name)."""

    def __init__(self, domain: int | None = None) -> None:
        require_cyclonedds()
        from cyclonedds.core import DDSException
        from cyclonedds.domain import DomainParticipant

        self.domain = domain_id(domain)
        try:
            self.dp = DomainParticipant(self.domain)
        except DDSException as exc:
            raise TaskmonError(f"cannot join DDS domain {self.domain} ({exc}); check CYCLONEDDS_URI "
                               f"({os.environ.get('CYCLONEDDS_URI', 'unset')[:200]})") from None
        self._topics: dict[str, Any] = {}

    def topic(self, name: str, datatype: type[Any]) -> Any:
        from cyclonedds.topic import Topic

        from taskmon.ros2.msgs import dds_topic

        dds_name = dds_topic(name)
        known = self._topics.get(dds_name)
        if known is not None:
            if known.data_type is not datatype:
                raise TaskmonError(f"topic {name}: used with two message types ({known.data_type.__name__}, "
                                   f"{datatype.__name__})")
            return known
        self._topics[dds_name] = Topic(self.dp, dds_name, datatype)
        return self._topics[dds_name]

    def reader(self, name: str, datatype: type[Any], reliable: bool = False, depth: int = 100) -> Any:
        from cyclonedds.sub import DataReader

        return DataReader(self.dp, self.topic(name, datatype), qos=qos(reliable, depth))

    def writer(self, name: str, datatype: type[Any], reliable: bool = True, depth: int = 100) -> Any:
        from cyclonedds.pub import DataWriter

        return DataWriter(self.dp, self.topic(name, datatype), qos=qos(reliable, depth))


def wait_for_subscribers(writers: list[Any], timeout_s: float, settle_s: float = 0.3) -> bool:
    """Wait until every writer has a matched reader (at most ``timeout_s``); True when all matched."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(w.get_matched_subscriptions() for w in writers):
            time.sleep(settle_s)  # let the readers' side of discovery finish too
            return True
        time.sleep(0.05)
    return False
