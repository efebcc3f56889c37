"""The two arms by their roles, named once.

Every per-arm mapping in the project (poses, wrenches, joint positions, models,
priors) is keyed by these names; code that walks both arms walks them in this
order, the tool's first.
"""

ARMS: tuple[str, str] = ("tool", "probe")
