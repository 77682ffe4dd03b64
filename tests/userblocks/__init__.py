"""Blocks of a user's own, imported by the tests as ``userblocks.<module>:<function>``."""
