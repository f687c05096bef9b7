# omniform_msgs/msg/PolarState: a follower's polar state s = (rho, psi, beta) relative to the
# leader (Mariottini et al., IEEE T-RO 25(6) 2009, eq. 2): rho the distance from the leader to
# the follower's marker, m; psi its bearing in the leader's frame, rad; beta = theta_L - theta_F,
# rad. As an estimate, covariance is P(k|k), row-major over (rho, psi, beta); for a true state
# it is all zero.
#
# header.stamp    sample time
# header.frame_id the leader's body frame (e.g. leader/base_link)

std_msgs/Header header

float64 rho
float64 psi
float64 beta
float64[9] covariance
# det of the extended output Jacobian J_bar on this state (eq. 13), 1/(m s); NaN if not computed
float64 det_jbar
