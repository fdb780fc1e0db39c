"""Everything that compares with the source paper, one module a part of it: :mod:`.study`
(the simulation study: Tables 4 and 5, the R + l study), :mod:`.attenuation` (the vehicle
tests' attenuation tables, Tables 6-11, from tracked estimates), :mod:`.calibration` (the
identification of the chain from the paper's published results) and :mod:`.report`
(``dmf-cpva report``: the paper end to end); no rclpy."""
