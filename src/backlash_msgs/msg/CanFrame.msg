# One raw CAN frame as the can_bridge received or sent it (debug only: the
# bridge publishes them with its parameter publish_raw, default off).
# Topics: can/rx (frames received), can/tx (frames sent).

# header.stamp: receive time (can/rx: the interface's stamp when it is on the
# node clock, else the arrival time in the bridge) or send time (can/tx), on
# the node clock (s, ns). header.frame_id: the bus channel (e.g. "vcan0").
std_msgs/Header header

# Arbitration id (11-bit standard or 29-bit extended, see is_extended).
uint32 id

# Frame kind: extended (29-bit) id, remote request, error frame (id carries the
# error class bits then), CAN FD frame.
bool is_extended
bool is_remote
bool is_error
bool is_fd

# Data length code (-): the number of data bytes for classic CAN (0-8); for
# CAN FD the length (0-64).
uint8 dlc

# Payload bytes (classic CAN up to 8, CAN FD up to 64).
uint8[<=64] data
