"""Loaded at start-up by every Python process whose PYTHONPATH names this directory (a daemon under test):
makes the motion library's disk the one described by the control file in $DMPD_TEST_DISK (see
fs_faults.DiskFile)."""

import os

if os.environ.get("DMPD_TEST_DISK"):
    from fs_faults import DiskFile

    DiskFile(os.environ["DMPD_TEST_DISK"]).install()
