"""The artifact store: every on-disk format payloadctl reads or writes (docs/formats.md).

Submodules are imported on use, so the onboard runner can load `store.controller`
without pandas or pyarrow.
"""
