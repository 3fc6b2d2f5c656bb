"""MAVLink routing between the vehicle and any number of ground links (pure: no sockets).

The rules of MAVLink's routing guide: a router learns which systems it has heard on which link; a
message addressed to a system (target_system != 0) goes to the links where that system was heard
(never back to the link it came from); a broadcast (no target, or target 0) goes everywhere but its
source. A message for a system heard nowhere is dropped and counted. Bytes are forwarded as they
came, so sequence numbers and signatures survive.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field


@dataclass
class LinkCounters:
    rx_messages: int = 0
    tx_messages: int = 0
    bad_packets: int = 0
    dropped_no_route: int = 0
    unsigned: int = 0  # signing on: refused, no signature
    bad_signature: int = 0  # signing on: refused, signed with another key (or forged)
    replayed: int = 0  # signing on: refused, timestamp not newer than its stream's (or too old)
    foreign: int = 0  # datagrams from another sender than the link's peer, refused by the transport
    setup_signing: int = 0  # SETUP_SIGNING heard (never forwarded); accepted ones changed the key

    def summary(self) -> str:
        return (f"rx {self.rx_messages}, tx {self.tx_messages}, bad {self.bad_packets}, no route "
                f"{self.dropped_no_route}, unsigned {self.unsigned}, bad signature {self.bad_signature}, "
                f"replayed {self.replayed}, foreign {self.foreign}, setup_signing {self.setup_signing}")


@dataclass
class Router:
    seen: dict[str, set[int]] = field(default_factory=lambda: defaultdict(set))  # link -> systems heard there
    counters: dict[str, LinkCounters] = field(default_factory=lambda: defaultdict(LinkCounters))

    def forget(self, link: str) -> None:
        """A link went away (a TCP client closed): nothing routes to it any more."""
        self.seen.pop(link, None)

    def route(self, source: str, src_system: int, target_system: int, links: list[str]) -> list[str]:
        """The links a message from `source` (sent by src_system, for target_system; 0 = all) goes to."""
        self.seen[source].add(src_system)
        self.counters[source].rx_messages += 1
        others = [name for name in links if name != source]
        if target_system == 0:
            out = others
        else:
            out = [name for name in others if target_system in self.seen.get(name, ())]
            if not out:
                self.counters[source].dropped_no_route += 1
        for name in out:
            self.counters[name].tx_messages += 1
        return out
