!> Wall-clock timers for every phase of a step (the cost side of "accuracy against cost").
module asph_timers
  use asph_kinds, only: dp, i8
  implicit none
  private
  public :: timers_t, n_phases, phase_names, PH_NEIGHBOURS, PH_DENSITY, PH_FORCES, &
            PH_INTEGRATE, PH_CHECKS, PH_TIMESTEP, PH_GRAVITY, PH_SMOOTHING, timer_start, timer_stop, timers_reset

  integer, parameter :: n_phases = 8
  integer, parameter :: PH_NEIGHBOURS = 1, PH_DENSITY = 2, PH_FORCES = 3, PH_INTEGRATE = 4, &
                        PH_CHECKS = 5, PH_TIMESTEP = 6, PH_GRAVITY = 7, PH_SMOOTHING = 8
  character(len=12), parameter :: phase_names(n_phases) = [character(len=12) :: &
    'neighbours', 'density', 'forces', 'integrate', 'checks', 'timestep', 'gravity', 'smoothing']

  type :: timers_t
    real(dp) :: seconds(n_phases) = 0.0_dp
    integer(i8) :: started(n_phases) = 0
  end type timers_t

contains

  subroutine timer_start(t, phase)
    type(timers_t), intent(inout) :: t
    integer, intent(in) :: phase
    call system_clock(t%started(phase))
  end subroutine timer_start

  subroutine timer_stop(t, phase)
    type(timers_t), intent(inout) :: t
    integer, intent(in) :: phase
    integer(i8) :: now, rate
    call system_clock(now, rate)
    t%seconds(phase) = t%seconds(phase) + real(now - t%started(phase), dp)/real(rate, dp)
  end subroutine timer_stop

  subroutine timers_reset(t)
    type(timers_t), intent(inout) :: t
    t%seconds = 0.0_dp
  end subroutine timers_reset
end module asph_timers
