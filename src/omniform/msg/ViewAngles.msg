# omniform_msgs/msg/ViewAngles: the view angles of one follower at one camera frame
# (Mariottini et al., IEEE T-RO 25(6) 2009, eq. 3). Angles in rad, in (-pi, pi]; NaN where not
# measured (a follower not seen). The estimator fuses y = (psi, beta).
#
# header.stamp    time of the camera frame
# header.frame_id the leader's body frame (e.g. leader/base_link)

std_msgs/Header header

# bearing of the follower's centre C in the leader's camera
float64 xi
# bearing of the follower's marker P in the leader's camera
float64 psi
# bearing of the leader's centre in the follower's camera
float64 eta
# relative heading theta_L - theta_F = -xi + eta + pi (mod 2 pi); NaN: compose it from xi, eta
float64 beta
