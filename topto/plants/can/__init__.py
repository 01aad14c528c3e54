"""A simulated set of CiA 402 servo drives on a CAN bus, backed by a simulated arm.

:mod:`.drives` answers NMT, SDO, PDO and SYNC like a drive (on any python-can bus);
:mod:`.socketcand` serves a virtual bus over TCP on 127.0.0.1 in the socketcand
protocol, so python-can's own ``socketcand`` interface reaches it from another
process; ``topto servo-sim`` (:mod:`.command`) runs both.
"""
