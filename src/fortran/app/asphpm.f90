!> asphpm: the standalone program.  `mpirun -np N asphpm SCENE [--out DIR] [--force]`
!>
!> Reads the scene with the engine's own reader (asph_scene, as the Python driver does),
!> the IC file DIR/<ic_file> that `asph ic SCENE` wrote, evolves to each output time with
!> asph_integrator's evolve and writes DIR/<snapshot_prefix>_NNN.h5 on rank 0 after each.
!> DIR defaults to out/<scene name>.  Each rank keeps its own slab (asph_domain) after
!> every rank reads the IC file; errors are agreed on collectively, the lowest failing
!> rank prints one line `asphpm: error: ...` to stderr and the program exits with the
!> error's code (asph_errors: 2 input, 3 state, 4 unavailable, 5 internal, 6 file I/O).
program asphpm
  use, intrinsic :: iso_fortran_env, only: output_unit, error_unit
  use mpi_f08
  use asph_kinds, only: dp, path_len, msg_len
  use asph_errors, only: ERR_INPUT, ERR_STATE, raise_error, last_error_message, last_error_facts, &
                         set_error_facts, error_facts_t
  use asph_state, only: state_t
  use asph_scene, only: read_scene
  use asph_domain, only: domain_init
  use asph_integrator, only: evolve
  use asph_clock, only: n_outputs
  use asph_physics, only: describe_physics
  use asph_timers, only: n_phases, phase_names
  use asph_snapshot, only: read_ic, write_snapshot, read_text_file
  use asph_exchange, only: gather_gas, gather_dm
  use asph_particles, only: gas_t, dm_t
  use asph_build_info, only: asph_version, asph_git_revision
  implicit none

  type(state_t) :: s
  integer :: e, rank, nranks

  call MPI_Init(e)
  call MPI_Comm_rank(MPI_COMM_WORLD, rank, e)
  call MPI_Comm_size(MPI_COMM_WORLD, nranks, e)
  call main()
  call MPI_Finalize(e)

contains

  subroutine main()
    character(len=path_len) :: scene_path, out_dir, ic_path
    character(len=path_len), allocatable :: targets(:)
    character(len=:), allocatable :: scene_text
    real(dp), allocatable :: times(:)
    real(dp) :: wall0, wall_start, tmax(n_phases)
    character(len=msg_len) :: text
    character(len=3) :: nnn
    logical :: force, help, exists, reached
    integer :: ierr, nout, k, steps0
    character(len=1) :: clock     ! 't', or 'a' (scale factor) with expansion
    type(gas_t) :: all_gas
    type(dm_t) :: all_dm

    call parse_arguments(scene_path, out_dir, force, help, ierr)
    call check(ierr)
    if (help) then
      if (rank == 0) call usage()
      return
    end if

    call read_scene(trim(scene_path), s%cfg, ierr)
    call check(ierr)
    clock = merge('a', 't', s%cfg%phys%expansion == 'eds')
    call domain_init(s%dom, MPI_COMM_WORLD%MPI_VAL, ierr)
    call check(ierr)
    if (len_trim(out_dir) == 0) out_dir = 'out/'//trim(s%cfg%name)
    if (s%cfg%ic_file(1:1) == '/') then
      ic_path = s%cfg%ic_file
    else
      ic_path = trim(out_dir)//'/'//trim(s%cfg%ic_file)
    end if

    nout = n_outputs(s%cfg%time)
    if (nout == 0) then
      times = [s%cfg%time%t_end]
    else
      times = s%cfg%time%outputs(1:nout)
    end if
    nout = size(times)
    allocate(targets(nout))
    do k = 1, nout
      write(nnn, '(i3.3)') k - 1
      targets(k) = trim(out_dir)//'/'//trim(s%cfg%snapshot_prefix)//'_'//nnn//'.h5'
    end do
    ! Never overwrite a snapshot unless asked: every name is checked before any work.
    if (rank == 0 .and. .not. force) then
      do k = 1, nout
        inquire(file=trim(targets(k)), exist=exists)
        if (exists) then
          call raise_error(ERR_INPUT, 'snapshot '''//trim(targets(k))//''' exists; use --force to overwrite', ierr)
          exit
        end if
      end do
    end if
    call check(ierr)

    call read_ic(trim(ic_path), s, ierr)
    call check(ierr)
    if (times(1) < s%t) then
      write(text, '(a,es12.5e3,a,es12.5e3)') 'scene '''//trim(scene_path)//''': the first output time ', times(1), &
        ' precedes the IC file''s time ', s%t
      call raise_error(ERR_INPUT, trim(text), ierr)
    end if
    call check(ierr)
    ! The snapshot records the scene file as given; on the resolved scene that `asph ic`
    ! writes (<out>/scene.nml) this is the text the Python driver records too.
    if (rank == 0) call read_text_file(trim(scene_path), scene_text, ierr)
    call check(ierr)

    if (rank == 0) then
      write(output_unit, '(a,i0,a,i0,a)') 'asphpm '//asph_version//' (git '//asph_git_revision//'): scene '''// &
        trim(s%cfg%name)//''' (', s%cfg%ndim, 'D) on ', nranks, ' rank(s); '//trim(describe_physics(s%cfg%phys))
      write(output_unit, '(a,i0,a,i0,a,es12.5e3)') 'asphpm: IC '''//trim(ic_path)//''': ', s%gas%n, ' gas, ', &
        s%dm%n, ' dark-matter particles at '//clock//' = ', s%t
      flush(output_unit)
    end if

    wall_start = MPI_Wtime()
    do k = 1, nout
      wall0 = MPI_Wtime()
      steps0 = int(s%step)
      do
        call evolve(s, times(k), 100000, reached, ierr)
        if (ierr /= 0 .or. reached) exit
      end do
      if (ierr == ERR_STATE) call write_crash_dump(out_dir, scene_text)   ! then check() exits with 3
      call check(ierr)
      call gather_gas(s%dom, s%cfg%ndim, s%gas, all_gas)     ! every particle, in the IC's order
      call gather_dm(s%dom, s%cfg%ndim, s%dm, all_dm)
      if (rank == 0) call write_snapshot(trim(targets(k)), s, all_gas, all_dm, scene_text, asph_version, &
                                         asph_git_revision, ierr)
      call check(ierr)
      if (rank == 0) then
        write(output_unit, '(a,es14.7e3,a,i0,a,i0,a)') 'asphpm: '//clock//' = ', s%t, '  steps ', s%step - steps0, &
          ' (total ', s%step, ')  wall '//seconds(MPI_Wtime() - wall0)//' s  -> '//trim(targets(k))
        flush(output_unit)
      end if
    end do

    call MPI_Reduce(s%timers%seconds, tmax, n_phases, MPI_DOUBLE_PRECISION, MPI_MAX, 0, MPI_COMM_WORLD, e)
    if (rank == 0) then
      write(output_unit, '(a)') 'asphpm: done in '//seconds(MPI_Wtime() - wall_start)// &
        ' s; time per phase (s, maximum over ranks):'
      do k = 1, n_phases
        write(output_unit, '(2x,a12,f12.4)') phase_names(k), tmax(k)
      end do
      flush(output_unit)
    end if
  end subroutine main

  !> After a state error (every rank has it, agreed): the state as it is, gathered, as
  !> DIR/<prefix>_crash.h5 (a name no good snapshot has), marked a crash dump; the error
  !> (and so the exit code 3) stands whatever the write does.
  subroutine write_crash_dump(out_dir, scene_text)
    character(len=*), intent(in) :: out_dir, scene_text
    type(gas_t) :: all_gas
    type(dm_t) :: all_dm
    character(len=path_len) :: path
    character(len=msg_len) :: message
    type(error_facts_t) :: facts
    integer :: werr, dummy
    message = last_error_message()
    facts = last_error_facts()
    path = trim(out_dir)//'/'//trim(s%cfg%snapshot_prefix)//'_crash.h5'
    call gather_gas(s%dom, s%cfg%ndim, s%gas, all_gas)
    call gather_dm(s%dom, s%cfg%ndim, s%dm, all_dm)
    if (rank == 0) then
      call write_snapshot(trim(path), s, all_gas, all_dm, scene_text, asph_version, asph_git_revision, &
                          werr, crash=.true.)
      if (werr == 0) write(error_unit, '(a)') 'asphpm: crash dump: '//trim(path)
    end if
    call raise_error(ERR_STATE, trim(message), dummy)    ! the state error stands
    call set_error_facts(facts)
  end subroutine write_crash_dump

  !> Seconds with three decimals and a leading zero.
  function seconds(x) result(text)
    real(dp), intent(in) :: x
    character(len=:), allocatable :: text
    character(len=32) :: buf
    write(buf, '(f20.3)') x
    text = trim(adjustl(buf))
  end function seconds

  subroutine parse_arguments(scene_path, out_dir, force, help, ierr)
    character(len=*), intent(out) :: scene_path, out_dir
    logical, intent(out) :: force, help
    integer, intent(out) :: ierr
    character(len=path_len) :: arg
    integer :: k, n, length, status
    scene_path = ''
    out_dir = ''
    force = .false.
    help = .false.
    ierr = 0
    n = command_argument_count()
    k = 0
    do while (k < n)
      k = k + 1
      call get_command_argument(k, arg, length, status)
      if (status /= 0) then
        call raise_error(ERR_INPUT, 'an argument is too long (see asphpm --help)', ierr)
        return
      end if
      select case (arg)
      case ('-h', '--help')
        help = .true.
        return
      case ('--force', '-f')
        force = .true.
      case ('--out', '-o')
        if (k == n) then
          call raise_error(ERR_INPUT, arg(1:length)//' needs a directory (see asphpm --help)', ierr)
          return
        end if
        k = k + 1
        call get_command_argument(k, out_dir, length, status)
      case default
        if (arg(1:6) == '--out=') then
          out_dir = arg(7:)
        else if (arg(1:1) == '-') then
          call raise_error(ERR_INPUT, 'unknown option '''//trim(arg)//''' (see asphpm --help)', ierr)
          return
        else if (len_trim(scene_path) > 0) then
          call raise_error(ERR_INPUT, 'more than one SCENE given: '''//trim(scene_path)//''' and '''// &
                           trim(arg)//''' (see asphpm --help)', ierr)
          return
        else
          scene_path = arg
        end if
      end select
    end do
    if (len_trim(scene_path) == 0) call raise_error(ERR_INPUT, 'no SCENE given (see asphpm --help)', ierr)
  end subroutine parse_arguments

  subroutine usage()
    write(output_unit, '(a)') &
      'usage: [mpirun -np N] asphpm SCENE [--out DIR] [--force]', &
      '', &
      'Evolve the scene SCENE (a namelist file) from the IC file DIR/<ic_file> that', &
      '`asph ic SCENE` wrote, and write DIR/<snapshot_prefix>_NNN.h5 at each output time', &
      '(&time outputs; t_end if there are none; scale factors with expansion = ''eds'').', &
      '', &
      'options:', &
      '  -o, --out DIR   directory of the IC file and the snapshots (default: out/<scene name>)', &
      '  -f, --force     overwrite existing snapshots (without it, any existing one is an error)', &
      '  -h, --help      show this help and exit', &
      '', &
      'exit status: 0 success, 2 bad input (arguments, scene, IC file), 3 the state became', &
      'invalid, 4 physics not available yet, 5 internal error, 6 a file could not be read or', &
      'written.  Errors are one line on stderr: asphpm: error: <message>', &
      '', &
      'asphpm '//asph_version//' (git '//asph_git_revision//')'
  end subroutine usage

  !> Collective: if any rank has ierr /= 0, the lowest such rank prints its message and
  !> every rank finalises MPI and exits with that rank's error code.
  subroutine check(ierr)
    integer, intent(in) :: ierr
    integer :: mine, first, code
    mine = nranks
    if (ierr /= 0) mine = rank
    call MPI_Allreduce(mine, first, 1, MPI_INTEGER, MPI_MIN, MPI_COMM_WORLD, e)
    if (first == nranks) return
    code = ierr
    call MPI_Bcast(code, 1, MPI_INTEGER, first, MPI_COMM_WORLD, e)
    if (rank == first) then
      write(error_unit, '(a)') 'asphpm: error: '//trim(last_error_message())
      flush(error_unit)
    end if
    call MPI_Finalize(e)
    call exit(code)
  end subroutine check
end program asphpm
