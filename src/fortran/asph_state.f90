!> All run state in one place: the configuration, the particles, the clock, the pair
!> list, the counters and the timers.  Whatever a restart needs lives here.
module asph_state
  use asph_kinds, only: dp, i8
  use asph_scene, only: config_t
  use asph_domain, only: domain_t
  use asph_particles, only: gas_t, dm_t
  use asph_neighbours, only: pairs_t
  use asph_timers, only: timers_t
  implicit none
  private
  public :: state_t

  type :: state_t
    type(config_t) :: cfg
    type(domain_t) :: dom
    type(gas_t) :: gas
    type(dm_t) :: dm
    type(pairs_t) :: pairs
    type(timers_t) :: timers
    real(dp) :: t = 0.0_dp            !< time (tau with expansion)
    real(dp) :: dt = 0.0_dp           !< the last step taken
    integer(i8) :: step = 0           !< steps taken since the start of the run
    real(dp) :: rho_bar_gas = 0.0_dp  !< mean gas density (total gas mass / box volume)
    logical :: forces_ready = .false. !< accelerations are those of the current state
  end type state_t
end module asph_state
