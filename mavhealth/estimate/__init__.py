"""From aligned steps to the filter's estimate: the flight gate (:mod:`.gate`) and the filter's life
cycle over a flight (:mod:`.estimator`). No MAVLink, files or judgement here."""
