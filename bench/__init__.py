"""The speed figures (``python -m bench``, ``make bench``), the fuzz driver (``python -m bench.fuzz``,
``make fuzz``), and what they share with the test suite: the in-process vehicle and the pymavlink ground
station (``harness``), the hostile traffic generators (``hostile``)."""
