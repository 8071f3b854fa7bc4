"""MAVLink I/O shared by the three programs: endpoints, parsing at the edge, tlogs.

It holds no flight logic and no ground truth, so every program may use it (as each uses pymavlink).
"""
