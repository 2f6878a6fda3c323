"""Sessions: every run logged to one MCAP file, read back for replay and reports.

Light on import (python-can loads ``rig.session.canio`` as a log-format plugin): the
writer, reader, replay and report live in their own modules.
"""
