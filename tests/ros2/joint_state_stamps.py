"""Joint states received from `softtrack run --ros2` against the trial's log: the graph's
stamps are the wall clock, the log's trial time, so a received message is the log's message
whose stamp is its own less one constant for the whole trial. Used by rclpy_check.py and
cyclone_check.py, whichever DDS decoded the messages (each has the fields of
sensor_msgs/msg/JointState)."""


def ns(stamp):
    return stamp.sec * 10**9 + stamp.nanosec


def check(received, logged, fail):
    """`received` and `logged` are JointState messages; `fail(why)` does not return. Gives the
    constant, in ns: the wall clock at trial time 0."""
    by_stamp = {ns(m.header.stamp): m for m in logged}
    # Where the arm rests, many messages are alike: the constant is found from those that are not.
    by_position = {}
    for t, m in by_stamp.items():
        by_position.setdefault(tuple(m.position), []).append(t)
    offsets = set()
    for m in received:
        t = by_position.get(tuple(m.position))
        if t is None:
            fail(f"a joint state received ({list(m.position)}) is no message of the log")
        if len(t) == 1:
            offsets.add(ns(m.header.stamp) - t[0])
    if len(offsets) != 1:
        fail(f"the stamps received are the log's plus {len(offsets)} different constants, not one")
    offset = offsets.pop()
    fields = lambda m: (list(m.name), list(m.position), list(m.velocity), list(m.effort))
    for m in received:
        ours = by_stamp.get(ns(m.header.stamp) - offset)
        if ours is None or fields(m) != fields(ours):
            fail(f"the joint state stamped {m.header.stamp} differs from the log's")
    return offset
