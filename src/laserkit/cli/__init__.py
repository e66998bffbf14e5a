"""The ``laserkit`` command line. The only part of laserkit that prints."""
