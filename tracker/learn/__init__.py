"""Learning the costs. Shared by both fits (numpy only; :mod:`tracker.fit` uses them too): the
labelled-sequence loader (:mod:`.data`), tracking and counting (:mod:`.evaluate`) and the
output-settings search (:mod:`.output_settings`). The learned model's own (torch): ground truth
y_hat per window, the structured hinge loss and its subgradient, end-to-end and piecewise
training, leave-sequences-out cross-validation and the matching evaluation."""
