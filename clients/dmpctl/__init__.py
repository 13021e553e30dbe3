"""dmpctl: the command-line client of the dmpd daemon."""
