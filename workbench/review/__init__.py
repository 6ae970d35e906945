"""The review page: a report served locally with a tag selector on each error and links into
rerun's web viewer at each error's frame (``python -m workbench.review``,
:mod:`workbench.review.cli`). It joins the annotations (:mod:`workbench.annotate`: the tags it
writes) and the replay (:mod:`workbench.replay`: the recordings it opens), and neither of them
imports it."""
