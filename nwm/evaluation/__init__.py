"""The parts of ``nwm eval`` by concern: the oracle's views and retrieval sets (``oracle``), per-example score
books with paired differences (``scores``), provenance (``provenance``) and the printed table (``report``)."""
