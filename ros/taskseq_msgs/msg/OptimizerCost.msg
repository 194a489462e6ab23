# One entry of the optimizer's cost history (/optimizer/cost): the cost after `update` updates
# (iterations) of `repetition` (a repetition, or a start of multi-start L-BFGS). Stamped 1 ms
# apart in (repetition, update) order, so a plot of the topic is the cost curve.

std_msgs/Header header
uint32 repetition
uint32 update
float64 cost
