"""The navigator, PX4's way: one mode per file, each a part of the commander that flies it.

fc/commander.py owns arming, modes and failsafes; each mode here turns its requests into moves
(fc/moves.py) on the shared state the commander holds (the reference, the leg being flown, the yaw):
base.py the moves every mode uses (stop, hold, fly through targets), takeoff.py, land.py (and the blind
Descend), hold.py (reposition), rtl.py (return and rally points), mission.py, orbit.py, offboard.py.
They are mixins of `Commander`: pure, no I/O, no clock.
"""
