"""From the filter's estimate to health levels: the basis they are judged on (:mod:`.basis`), which
motors can be judged (:mod:`.policy`), the output checks (:mod:`.outputs`), and the one owner of the
levels and the reported LOE (:mod:`.judge`)."""
