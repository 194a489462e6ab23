# The activations pi_k(t) of the tasks at one grid point of a taskseq plan (/activation).
# values[k] is the activation of tasks[k]; the values are in [0, 1] and sum to 1.

std_msgs/Header header
string[] tasks
float64[] values
