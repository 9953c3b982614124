"""The caps on untrusted input that were added for issue 19, in one place (bytes and counts).

Files (uploads, the recordings folder, ``vdamp replay``, ``report``, ``estimate``, ``identify``)
and whatever arrives on ``vdamp/**`` come from others: each cap below bounds what one of them
may cost, and its refusal names the file or key and the cap. The caps that were there before
stay where they are: a payload's size (``wire.MAX_PAYLOAD_BYTES``, checked before parsing or
copying), the devices the estimator keeps (``estimator_service.MAX_DEVICES``) and the dashboard
keeps (``dashboard.model.MAX_DEVICES``). docs/security.md lists them all.
"""

from __future__ import annotations

#: an MCAP chunk decompresses to at most this: checked on the size the chunk declares before
#: it is inflated; the streaming decompressor stops one byte past the declared size if that lies
#: (the recorder's chunks are 4 MiB; the mcap library's default is 1 MiB)
MAX_CHUNK_BYTES = 64 << 20
#: an MCAP file's chunks decompress to at most this, all together (the sum of their declared
#: sizes, checked when the file is opened, before any is inflated): about 56 h of ``vdamp
#: demo``'s one device at 1 kHz, whose recording inflates to 0.34 MB/s (docs/security.md)
MAX_FILE_BYTES = 64 << 30
#: ... and to at most this many times the file's own size (or INFLATE_FLOOR_BYTES, if more):
#: the recorder's chunks inflate 4 to 6 times (measured, docs/security.md); a 96 KB
#: file whose chunks inflate to 3 GiB costs minutes of parsing, not only memory
MAX_INFLATE_RATIO = 100
INFLATE_FLOOR_BYTES = 16 << 20
#: the channels (distinct keys) one recording holds at most; MCAP channel ids are 16-bit
MAX_RECORDED_CHANNELS = 4096
#: the dashboard's sample and estimate buffers together, all devices: a device that would take
#: the total past it takes the place of the one heard from longest ago (if silent), or waits
DASH_BUFFER_BYTES = 2 << 30
