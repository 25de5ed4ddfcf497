"""Applications built on the library: the ``volspring`` command
(:mod:`.cli`) and the browser demo (:mod:`.server`)."""
