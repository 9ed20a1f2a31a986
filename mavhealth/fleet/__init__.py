"""Fleets: many logs of many vehicles replayed in parallel into one history (``mavhealth fleet``).

``mavhealth fleet run LOG_OR_DIR... --db fleet.duckdb`` finds every log (:mod:`.discover`), replays each
through the same path as ``mavhealth replay`` (:mod:`.work`, run in the worker processes of a Dask
cluster: :mod:`.batch`) and commits each flight's results to a DuckDB file as it arrives
(:mod:`.history`); the vehicle a flight belongs to is picked by :mod:`.vehicles` from what the log says
(:mod:`.logmeta` adds what the replay does not read: the GPS/UTC time, the firmware, a board id).
``mavhealth fleet status --db fleet.duckdb`` prints each vehicle's flights and its worst motors.
:mod:`.command` is the command line of both.

Nothing here is imported by the rest of the package: ``mavhealth.cli`` registers the subcommand
through :func:`.command.add_fleet_parser`, which imports neither Dask nor DuckDB until a fleet command
runs.
"""
