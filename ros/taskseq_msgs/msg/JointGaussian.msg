# A Gaussian over joint positions: one task's joint reference N(mean, covariance) at one grid
# point (/reference/joints/<task>). name[i] names mean[i]; covariance is row-major, d x d with
# d = len(name), in rad^2 (m^2 for prismatic joints).

std_msgs/Header header
string[] name
float64[] mean
float64[] covariance
