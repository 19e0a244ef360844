!> Checkpoints: the one list of the run state a continuation needs (docs/restart.md).
!>
!> `run_state_fields` names every array and scalar of a rank's state_t that the next step
!> reads, in one place: the per-particle fields of gas and dark matter (own particles
!> 1..n, then the halo copies), the pair list with its build positions, the halo's
!> routing, and the scalars (clock, step, last dt, the timeline of the time bins, the
!> counters and timers).  A writer or reader (`field_io_t`, e.g. asph_checkpoint_io's
!> HDF5 file) receives each as a flat buffer with its number of components per item:
!> float64 for reals, int64 for integers (exact).  Storing the rank's arrays as they are,
!> halo, pair list and particle order included, is what makes a restart on the same rank
!> count continue bit for bit: the pair list built at an earlier step (with its skin) and
!> its order, the forces of the present state, the last dt, and the timeline are all
!> restored rather than recomputed.  The per-particle fields are the rows of the field
!> table (asph_particles' gas_fields and dm_fields) flagged run_state: a field added there
!> is checkpointed without an edit here.
!>
!> This module does no I/O (it is part of the core the Python extension links).
module asph_checkpoint
  use asph_kinds, only: dp, i8
  use asph_state, only: state_t
  use asph_timers, only: n_phases
  use asph_particles, only: gas_fields, dm_fields, gas_view, dm_view, set_gas_field, set_dm_field, field_view_t, &
                            COMP_ONE, COMP_VEC, KIND_REAL
  implicit none
  private
  public :: field_io_t, run_state_fields, checksum_add_reals, checksum_add_ints, checksum_add_text, &
            CK_GAS, CK_DM, CK_LIST, checkpoint_format_version, n_state_ints, n_state_reals, &
            mem_io_t, field_entry_t, prepare_reshare

  !> Bump when the content or meaning of a checkpoint changes: older files are refused.
  integer, parameter :: checkpoint_format_version = 2   ! 2: fields in the table's order

  !> What an item of a field is: a gas particle (own, then halo copies), a dark-matter
  !> particle, or something else (pairs, halo routing, scalars: not per particle).
  integer, parameter :: CK_GAS = 1, CK_DM = 2, CK_LIST = 3

  integer, parameter :: n_state_ints = 22
  integer, parameter :: n_state_reals = 14 + n_phases

  !> A checkpoint writer or reader.  `writing`: the fields are handed to it (`found` tells
  !> whether the array exists); else it fills `buf`, `ncomp` and `found`.
  type, abstract :: field_io_t
    logical :: writing = .true.
  contains
    procedure(io_reals), deferred :: reals
    procedure(io_ints), deferred :: ints
  end type field_io_t

  abstract interface
    subroutine io_reals(io, name, kind, ncomp, buf, found)
      import :: field_io_t, dp
      class(field_io_t), intent(inout) :: io
      character(len=*), intent(in) :: name
      integer, intent(in) :: kind
      integer, intent(inout) :: ncomp
      real(dp), allocatable, intent(inout) :: buf(:)
      logical, intent(inout) :: found
    end subroutine io_reals
    subroutine io_ints(io, name, kind, ncomp, buf, found)
      import :: field_io_t, i8
      class(field_io_t), intent(inout) :: io
      character(len=*), intent(in) :: name
      integer, intent(in) :: kind
      integer, intent(inout) :: ncomp
      integer(i8), allocatable, intent(inout) :: buf(:)
      logical, intent(inout) :: found
    end subroutine io_ints
  end interface

  !> One field held in memory (mem_io_t): what the Python driver reads and writes
  !> through the f2py layer (asph_checkpoint_api).
  type :: field_entry_t
    character(len=32) :: name = ''
    integer :: kind = 0, ncomp = 1
    logical :: is_int = .false., found = .false.
    real(dp), allocatable :: r(:)
    integer(i8), allocatable :: iv(:)
  end type field_entry_t

  !> The fields in memory, in run_state_fields' order: collected (writing), or handed back
  !> by name (reading; a name not put is absent).
  type, extends(field_io_t) :: mem_io_t
    integer :: n = 0
    type(field_entry_t), allocatable :: e(:)
  contains
    procedure :: reals => mem_reals
    procedure :: ints => mem_ints
    procedure :: add => mem_add
    procedure :: find => mem_find
  end type mem_io_t

contains

  !> Every piece of a rank's run state, in one place (writing: handed to io; reading: taken
  !> from io and allocated to the stored sizes).  The scalars come first, so that a reader
  !> knows the counts before the arrays.
  subroutine run_state_fields(s, io)
    type(state_t), intent(inout) :: s
    class(field_io_t), intent(inout) :: io
    integer :: nd, k
    nd = s%cfg%ndim
    call scalars(s, io)
    ! gas (PartType0): own particles 1..n, halo copies n+1..n+n_ghost; dark matter
    ! (PartType1): every run-state row of the field table
    do k = 1, size(gas_fields)
      if (gas_fields(k)%run_state) call gas_field_io(io, s, k)
    end do
    do k = 1, size(dm_fields)
      if (dm_fields(k)%run_state) call dm_field_io(io, s, k)
    end do
    ! the pair list of the last build (PHYSICS.md §3.6: reused while complete) and the halo
    ! routing it was built with: rebuilt at another step they would give other sums
    call i4_1(io, 'pairs/i', CK_LIST, s%pairs%i)
    call i4_1(io, 'pairs/j', CK_LIST, s%pairs%j)
    call r2(io, 'pairs/x_build', CK_LIST, nd, s%pairs%x_build)
    call r1(io, 'pairs/r_build', CK_LIST, s%pairs%r_build)
    call r3(io, 'pairs/m_build', CK_LIST, nd, s%pairs%m_build)
    ! each build kernel's half-width: the per-particle rebuild (rebuild_rows) reads it
    call r1(io, 'pairs/e_build', CK_LIST, s%pairs%e_build)
    call i4_1(io, 'halo/send_idx', CK_LIST, s%halo%send_idx)
    call i4_1(io, 'halo/scnt', CK_LIST, s%halo%scnt)
    call i4_1(io, 'halo/sdsp', CK_LIST, s%halo%sdsp)
    call i4_1(io, 'halo/rcnt', CK_LIST, s%halo%rcnt)
    call i4_1(io, 'halo/rdsp', CK_LIST, s%halo%rdsp)
  end subroutine run_state_fields

  !> The scalars of state_t and its parts as two vectors (integers exact in int64, reals
  !> as they are); the names are documented in docs/restart.md in this order.
  subroutine scalars(s, io)
    type(state_t), intent(inout) :: s
    class(field_io_t), intent(inout) :: io
    integer(i8), allocatable :: iv(:)
    real(dp), allocatable :: rv(:)
    integer :: nc
    logical :: found
    if (io%writing) then
      iv = [int(s%gas%n, i8), int(s%gas%n_ghost, i8), int(s%dm%n, i8), s%step, s%dt_particle, &
            merge(1_i8, 0_i8, s%forces_ready), merge(1_i8, 0_i8, s%shared_out), int(s%order_cells, i8), &
            int(s%n_gas_total, i8), int(s%n_dm_total, i8), &
            int(s%pairs%n, i8), int(s%pairs%builds, i8), int(s%pairs%reuses, i8), int(s%pairs%total_reuses, i8), &
            int(s%pairs%candidates, i8), int(s%halo%nsend, i8), int(s%halo%nrecv, i8), &
            merge(1_i8, 0_i8, s%tl%open), int(s%tl%max_bins, i8), s%tl%nticks, s%tl%ti, s%grav%evaluations, &
            int(s%grav%lr_bin, i8), s%grav%lr_beg, s%grav%lr_end]
      rv = [s%t, s%dt, s%tau, s%hubble_tau, s%dt_try, s%rho_bar_gas, s%pairs%eta_build, s%pairs%median_build, &
            s%tl%w0, s%tl%dw, real(s%tl%syncs, dp), real(s%tl%gas_updates, dp), s%timers%seconds, &
            real(s%tl%dm_updates, dp), real(s%tl%wakes, dp)]   ! counters: exact below 2^53
      nc = 1
      found = .true.
      call io%ints('state/ints', CK_LIST, nc, iv, found)
      call io%reals('state/reals', CK_LIST, nc, rv, found)
      return
    end if
    found = .false.
    call io%ints('state/ints', CK_LIST, nc, iv, found)
    if (found) then
      s%gas%n = int(iv(1))
      s%gas%n_ghost = int(iv(2))
      s%dm%n = int(iv(3))
      s%step = iv(4)
      s%dt_particle = iv(5)
      s%forces_ready = iv(6) /= 0
      s%shared_out = iv(7) /= 0
      s%order_cells = int(iv(8))
      s%n_gas_total = int(iv(9))
      s%n_dm_total = int(iv(10))
      s%pairs%n = int(iv(11))
      s%pairs%builds = int(iv(12))
      s%pairs%reuses = int(iv(13))
      s%pairs%total_reuses = int(iv(14))
      s%pairs%candidates = int(iv(15))
      s%halo%nsend = int(iv(16))
      s%halo%nrecv = int(iv(17))
      s%tl%open = iv(18) /= 0
      s%tl%max_bins = int(iv(19))
      s%tl%nticks = iv(20)
      s%tl%ti = iv(21)
      s%grav%evaluations = iv(22)
      if (size(iv) >= 25) then          ! the long-range step (checkpoints before it: none)
        s%grav%lr_bin = int(iv(23))
        s%grav%lr_beg = iv(24)
        s%grav%lr_end = iv(25)
      end if
    end if
    found = .false.
    call io%reals('state/reals', CK_LIST, nc, rv, found)
    if (found) then
      s%t = rv(1)
      s%dt = rv(2)
      s%tau = rv(3)
      s%hubble_tau = rv(4)
      s%dt_try = rv(5)
      s%rho_bar_gas = rv(6)
      s%pairs%eta_build = rv(7)
      s%pairs%median_build = rv(8)
      s%tl%w0 = rv(9)
      s%tl%dw = rv(10)
      s%tl%syncs = int(rv(11), i8)
      s%tl%gas_updates = int(rv(12), i8)
      s%timers%seconds = rv(13:12 + n_phases)
      s%tl%dm_updates = int(rv(13 + n_phases), i8)
      s%tl%wakes = int(rv(14 + n_phases), i8)
    end if
  end subroutine scalars

  ! ------------------------------------------------ one field of the table to or from the io
  !> Row k of gas_fields as the checkpoint's 'gas/<name>': all its allocated items (own
  !> particles and halo copies); read back into a field allocated to the stored count.
  subroutine gas_field_io(io, s, k)
    class(field_io_t), intent(inout) :: io
    type(state_t), intent(inout), target :: s
    integer, intent(in) :: k
    character(len=:), allocatable :: name
    real(dp), allocatable :: rbuf(:)
    integer(i8), allocatable :: ibuf(:)
    integer :: n
    name = 'gas/'//trim(gas_fields(k)%name)
    if (io%writing) then
      call write_view(io, name, CK_GAS, gas_fields(k)%kind, words(gas_fields(k)%comps, s%cfg%ndim), &
                      gas_view(s%gas, k))
      return
    end if
    call read_buffer(io, name, CK_GAS, gas_fields(k)%kind, words(gas_fields(k)%comps, s%cfg%ndim), rbuf, ibuf, n)
    call set_gas_field(s%gas, k, s%cfg%ndim, n)            ! n < 0 (not stored): released
    if (n >= 0) call fill_view(gas_view(s%gas, k), rbuf, ibuf)
  end subroutine gas_field_io

  !> Row k of dm_fields as 'dm/<name>'.
  subroutine dm_field_io(io, s, k)
    class(field_io_t), intent(inout) :: io
    type(state_t), intent(inout), target :: s
    integer, intent(in) :: k
    character(len=:), allocatable :: name
    real(dp), allocatable :: rbuf(:)
    integer(i8), allocatable :: ibuf(:)
    integer :: n
    name = 'dm/'//trim(dm_fields(k)%name)
    if (io%writing) then
      call write_view(io, name, CK_DM, dm_fields(k)%kind, words(dm_fields(k)%comps, s%cfg%ndim), dm_view(s%dm, k))
      return
    end if
    call read_buffer(io, name, CK_DM, dm_fields(k)%kind, words(dm_fields(k)%comps, s%cfg%ndim), rbuf, ibuf, n)
    call set_dm_field(s%dm, k, s%cfg%ndim, n)
    if (n >= 0) call fill_view(dm_view(s%dm, k), rbuf, ibuf)
  end subroutine dm_field_io

  !> Words per particle of a field with `comps` components in nd dimensions.
  integer function words(comps, nd)
    integer, intent(in) :: comps, nd
    select case (comps)
    case (COMP_ONE)
      words = 1
    case (COMP_VEC)
      words = nd
    case default
      words = nd*nd
    end select
  end function words

  !> A field's data to the io (marked absent when it is not allocated): reals as they are,
  !> integers as int64 (exact).
  subroutine write_view(io, name, ck, kind, nc, v)
    class(field_io_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: ck, kind, nc
    type(field_view_t), intent(in) :: v
    real(dp), allocatable :: rbuf(:)
    integer(i8), allocatable :: ibuf(:)
    integer :: ncomp
    logical :: found
    ncomp = nc
    if (kind == KIND_REAL) then
      found = associated(v%r)
      if (found) rbuf = reshape(v%r, [size(v%r)])
      call io%reals(name, ck, ncomp, rbuf, found)
    else
      found = associated(v%i) .or. associated(v%l)
      if (associated(v%i)) ibuf = int(reshape(v%i, [size(v%i)]), i8)
      if (associated(v%l)) ibuf = reshape(v%l, [size(v%l)])
      call io%ints(name, ck, ncomp, ibuf, found)
    end if
  end subroutine write_view

  !> A stored field into rbuf (reals) or ibuf (integers); n its particle count, -1 if the
  !> checkpoint does not hold it.
  subroutine read_buffer(io, name, ck, kind, nc, rbuf, ibuf, n)
    class(field_io_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: ck, kind, nc
    real(dp), allocatable, intent(inout) :: rbuf(:)
    integer(i8), allocatable, intent(inout) :: ibuf(:)
    integer, intent(out) :: n
    integer :: ncomp
    logical :: found
    ncomp = nc
    found = .false.
    n = -1
    if (kind == KIND_REAL) then
      call io%reals(name, ck, ncomp, rbuf, found)
      if (found) n = size(rbuf)/max(1, ncomp)
    else
      call io%ints(name, ck, ncomp, ibuf, found)
      if (found) n = size(ibuf)/max(1, ncomp)
    end if
  end subroutine read_buffer

  !> The freshly allocated field's view filled from the buffer read_buffer gave.
  subroutine fill_view(v, rbuf, ibuf)
    type(field_view_t), intent(in) :: v
    real(dp), allocatable, intent(in) :: rbuf(:)
    integer(i8), allocatable, intent(in) :: ibuf(:)
    if (associated(v%r)) v%r = reshape(rbuf, shape(v%r))
    if (associated(v%i)) v%i = int(reshape(ibuf, shape(v%i)))
    if (associated(v%l)) v%l = reshape(ibuf, shape(v%l))
  end subroutine fill_view

  ! ------------------------------------------------ one array to or from the io
  subroutine r1(io, name, kind, a)
    class(field_io_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind
    real(dp), allocatable, intent(inout) :: a(:)
    real(dp), allocatable :: buf(:)
    integer :: nc
    logical :: found
    nc = 1
    found = allocated(a)
    if (io%writing) then
      if (found) buf = a
      call io%reals(name, kind, nc, buf, found)
      return
    end if
    call io%reals(name, kind, nc, buf, found)
    if (allocated(a)) deallocate(a)
    if (found) call move_alloc(buf, a)
  end subroutine r1

  subroutine r2(io, name, kind, nd, a)
    class(field_io_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind, nd
    real(dp), allocatable, intent(inout) :: a(:, :)
    real(dp), allocatable :: buf(:)
    integer :: nc
    logical :: found
    found = allocated(a)
    if (io%writing) then
      nc = nd
      if (found) then
        nc = size(a, 1)
        buf = reshape(a, [size(a)])
      end if
      call io%reals(name, kind, nc, buf, found)
      return
    end if
    nc = nd
    call io%reals(name, kind, nc, buf, found)
    if (allocated(a)) deallocate(a)
    if (found) then
      ! allocate, then fill: gfortran's allocation on assignment from reshape leaves the
      ! descriptor's span unset, which the field table's pointer views then read
      allocate(a(nc, size(buf)/max(1, nc)))
      a = reshape(buf, shape(a))
    end if
  end subroutine r2

  subroutine r3(io, name, kind, nd, a)
    class(field_io_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind, nd
    real(dp), allocatable, intent(inout) :: a(:, :, :)
    real(dp), allocatable :: buf(:)
    integer :: nc
    logical :: found
    found = allocated(a)
    nc = nd*nd
    if (io%writing) then
      if (found) buf = reshape(a, [size(a)])
      call io%reals(name, kind, nc, buf, found)
      return
    end if
    call io%reals(name, kind, nc, buf, found)
    if (allocated(a)) deallocate(a)
    if (found) then
      allocate(a(nd, nd, size(buf)/(nd*nd)))   ! allocate, then fill (as r2)
      a = reshape(buf, shape(a))
    end if
  end subroutine r3

  subroutine i4_1(io, name, kind, a)
    class(field_io_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind
    integer, allocatable, intent(inout) :: a(:)
    integer(i8), allocatable :: buf(:)
    integer :: nc
    logical :: found
    nc = 1
    found = allocated(a)
    if (io%writing) then
      if (found) buf = int(a, i8)
      call io%ints(name, kind, nc, buf, found)
      return
    end if
    call io%ints(name, kind, nc, buf, found)
    if (allocated(a)) deallocate(a)
    if (found) then
      allocate(a(size(buf)))                     ! allocate, then fill (as r2)
      a = int(buf)
    end if
  end subroutine i4_1

  ! ------------------------------------------------ in memory
  subroutine mem_add(io, entry)
    class(mem_io_t), intent(inout) :: io
    type(field_entry_t), intent(in) :: entry
    type(field_entry_t), allocatable :: grown(:)
    if (.not. allocated(io%e)) allocate(io%e(64))
    if (io%n == size(io%e)) then
      allocate(grown(2*size(io%e)))
      grown(1:io%n) = io%e(1:io%n)
      call move_alloc(grown, io%e)
    end if
    io%n = io%n + 1
    io%e(io%n) = entry
  end subroutine mem_add

  integer function mem_find(io, name) result(k)
    class(mem_io_t), intent(in) :: io
    character(len=*), intent(in) :: name
    do k = 1, io%n
      if (io%e(k)%name == name) return
    end do
    k = 0
  end function mem_find

  subroutine mem_reals(io, name, kind, ncomp, buf, found)
    class(mem_io_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind
    integer, intent(inout) :: ncomp
    real(dp), allocatable, intent(inout) :: buf(:)
    logical, intent(inout) :: found
    type(field_entry_t) :: entry
    integer :: k
    if (io%writing) then
      entry%name = name
      entry%kind = kind
      entry%ncomp = ncomp
      entry%found = found
      if (found) entry%r = buf
      if (.not. found) allocate(entry%r(0))
      call io%add(entry)
      return
    end if
    k = io%find(name)
    found = .false.
    if (k == 0) return
    if (.not. io%e(k)%found .or. .not. allocated(io%e(k)%r)) return
    found = .true.
    buf = io%e(k)%r
  end subroutine mem_reals

  subroutine mem_ints(io, name, kind, ncomp, buf, found)
    class(mem_io_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind
    integer, intent(inout) :: ncomp
    integer(i8), allocatable, intent(inout) :: buf(:)
    logical, intent(inout) :: found
    type(field_entry_t) :: entry
    integer :: k
    if (io%writing) then
      entry%name = name
      entry%kind = kind
      entry%ncomp = ncomp
      entry%is_int = .true.
      entry%found = found
      if (found) entry%iv = buf
      if (.not. found) allocate(entry%iv(0))
      call io%add(entry)
      return
    end if
    k = io%find(name)
    found = .false.
    if (k == 0) return
    if (.not. io%e(k)%found .or. .not. allocated(io%e(k)%iv)) return
    found = .true.
    buf = io%e(k)%iv
  end subroutine mem_ints

  !> After every rank read all ranks' own particles (a checkpoint of another rank count):
  !> no halo copies, no pair list; resume_run shares the particles out again.
  subroutine prepare_reshare(s)
    type(state_t), intent(inout) :: s
    if (allocated(s%gas%m)) s%gas%n = size(s%gas%m)
    s%gas%n_ghost = 0
    if (allocated(s%dm%m)) s%dm%n = size(s%dm%m)
    s%pairs%n = 0
    s%pairs%reuses = 0
    s%halo%nsend = 0
    s%halo%nrecv = 0
  end subroutine prepare_reshare

  ! ------------------------------------------------ checksum
  !> Fletcher-64 over 32-bit words (modulo 2^32 - 1, so no sum overflows int64): c(1) the
  !> sum of the words, c(2) the sum of the running sums (order-sensitive).  Start c = 0.
  subroutine checksum_add_ints(c, words)
    integer(i8), intent(inout) :: c(2)
    integer(i8), intent(in) :: words(:)
    integer(i8), parameter :: modulus = 4294967295_i8, low = 4294967295_i8
    integer :: k
    do k = 1, size(words)
      c(1) = mod(c(1) + iand(words(k), low), modulus)
      c(2) = mod(c(2) + c(1), modulus)
      c(1) = mod(c(1) + iand(ishft(words(k), -32), low), modulus)
      c(2) = mod(c(2) + c(1), modulus)
    end do
  end subroutine checksum_add_ints

  subroutine checksum_add_reals(c, values)
    integer(i8), intent(inout) :: c(2)
    real(dp), intent(in) :: values(:)
    if (size(values) > 0) call checksum_add_ints(c, transfer(values, 0_i8, size(values)))
  end subroutine checksum_add_reals

  subroutine checksum_add_text(c, text)
    integer(i8), intent(inout) :: c(2)
    character(len=*), intent(in) :: text
    integer :: k
    call checksum_add_ints(c, [(int(ichar(text(k:k)), i8), k = 1, len(text))])
  end subroutine checksum_add_text
end module asph_checkpoint
