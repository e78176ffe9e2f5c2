"""Drive-folder input and output (docs/formats.md).

:func:`read_drive` reads and validates a folder and aligns every sensor onto the IMU time grid;
:func:`write_drive` writes one atomically from raw per-sensor arrays in file units, and
:func:`from_arrays` makes the same :class:`DriveFolder` from those arrays in memory;
:func:`read_table` is the validated low-level text reader they use.  Every bad input raises
:class:`navjax.errors.NavjaxError` naming the file and line (or drive.toml field).
"""

from navjax.io.drive import Drive, DriveFolder, Truth, align, from_arrays, gnss_table, read_drive, write_drive
from navjax.io.textfiles import read_table

__all__ = ["Drive", "DriveFolder", "Truth", "align", "from_arrays", "gnss_table", "read_drive", "read_table", "write_drive"]
