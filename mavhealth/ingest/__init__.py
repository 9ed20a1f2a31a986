"""Everything that reads the outside world: MAVLink links and logs (the only place, with
``sinks/gcs.py``, that imports pymavlink), decoding into the project's records, time alignment."""
