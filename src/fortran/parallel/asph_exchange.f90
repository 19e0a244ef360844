!> Moving particles between the ranks of the slab decomposition (asph_domain):
!>
!> * migration: a rank's particles that left its slab go to the rank that owns them
!>   (MPI_Alltoallv of whole particle records); the arrivals and the stayers are then put in
!>   cell order (slab axis slowest), which the PM's CIC loops and the pair sums like, and
!>   which makes a rank's particle order a function of its particle set alone;
!> * the halo: copies of the particles another rank's pairs need (within the larger of the
!>   two search radii of its slab, along the slab axis only), appended after that rank's own
!>   particles, refreshed with their owners' current values whenever the pair sums need them;
!> * gathering: every particle on every rank, in the loaded order (`seq`), for snapshots,
!>   the Python driver and diagnostics.
!>
!> A record is one particle's every allocated array packed into real(dp) words (integers
!> by bit copy with transfer), so what is moved is exactly what the physics allocated.
module asph_exchange
  use mpi_f08
  use asph_kinds, only: dp, i8
  use asph_domain, only: domain_t, owner_of, slab_distance
  use asph_particles, only: gas_t, dm_t, resize_gas, resize_dm, allocate_gas_like, allocate_dm, allocate_bins
  use asph_sort, only: sort_by_keys
  implicit none
  private
  public :: halo_t, migrate_gas, migrate_dm, build_halo, refresh_halo, gather_gas, gather_dm, &
            keep_owned_gas, keep_owned_dm, dm_outside_slab, refresh_halo_ints

  !> Which of this rank's particles go to which rank as halo copies, and where the copies
  !> from the other ranks land (in doubles: counts and displacements times the record size).
  type :: halo_t
    integer, allocatable :: send_idx(:)            !< own particles to send, grouped by rank
    integer, allocatable :: scnt(:), sdsp(:)       !< (0:nranks-1) particles sent to each rank
    integer, allocatable :: rcnt(:), rdsp(:)       !< (0:nranks-1) copies received from each
    integer :: nsend = 0, nrecv = 0
  end type halo_t

contains

  ! ------------------------------------------------------------------ records

  integer function gas_record_size(gas, nd) result(k)
    type(gas_t), intent(in) :: gas
    integer, intent(in) :: nd
    k = 2 + 4*nd + 11
    if (allocated(gas%gacc)) k = k + nd
    if (allocated(gas%metric)) k = k + 2*nd*nd + 2
    if (allocated(gas%sigma)) k = k + nd*nd
    if (allocated(gas%visc_hold)) k = k + 2
    if (allocated(gas%psi)) k = k + nd*nd
    if (allocated(gas%tbin)) k = k + 3
  end function gas_record_size

  subroutine pack_gas(gas, nd, i, rec)
    type(gas_t), intent(in) :: gas
    integer, intent(in) :: nd, i
    real(dp), intent(out) :: rec(:)
    integer :: p
    p = 0
    call put([transfer(gas%seq(i), 1.0_dp), transfer(gas%id(i), 1.0_dp)])
    call put(gas%x(:, i))
    call put(gas%v(:, i))
    call put(gas%vf(:, i))
    call put(gas%acc(:, i))
    call put([gas%m(i), gas%u(i), gas%uf(i), gas%rho(i), gas%h(i), gas%dudt(i), gas%divv(i), &
              gas%pres(i), gas%cs(i), gas%mu_max(i), gas%visc_on(i)])
    if (allocated(gas%gacc)) call put(gas%gacc(:, i))
    if (allocated(gas%metric)) then
      call put(reshape(gas%metric(:, :, i), [nd*nd]))
      call put(reshape(gas%gmap(:, :, i), [nd*nd]))
      call put([gas%h_lo(i), gas%h_hi(i)])
    end if
    if (allocated(gas%sigma)) call put(reshape(gas%sigma(:, :, i), [nd*nd]))
    if (allocated(gas%visc_hold)) call put([real(gas%visc_hold(i), dp), gas%approach(i)])
    if (allocated(gas%psi)) call put(reshape(gas%psi(:, :, i), [nd*nd]))
    if (allocated(gas%tbin)) call put([real(gas%tbin(i), dp), transfer(gas%ti_beg(i), 1.0_dp), &
                                       transfer(gas%ti_end(i), 1.0_dp)])
  contains
    subroutine put(vals)
      real(dp), intent(in) :: vals(:)
      rec(p + 1:p + size(vals)) = vals
      p = p + size(vals)
    end subroutine put
  end subroutine pack_gas

  subroutine unpack_gas(gas, nd, i, rec)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: nd, i
    real(dp), intent(in) :: rec(:)
    integer :: p
    p = 2
    gas%seq(i) = transfer(rec(1), 1_i8)
    gas%id(i) = transfer(rec(2), 1_i8)
    gas%x(:, i) = take(nd)
    gas%v(:, i) = take(nd)
    gas%vf(:, i) = take(nd)
    gas%acc(:, i) = take(nd)
    gas%m(i) = rec(p + 1)
    gas%u(i) = rec(p + 2)
    gas%uf(i) = rec(p + 3)
    gas%rho(i) = rec(p + 4)
    gas%h(i) = rec(p + 5)
    gas%dudt(i) = rec(p + 6)
    gas%divv(i) = rec(p + 7)
    gas%pres(i) = rec(p + 8)
    gas%cs(i) = rec(p + 9)
    gas%mu_max(i) = rec(p + 10)
    gas%visc_on(i) = rec(p + 11)
    p = p + 11
    if (allocated(gas%gacc)) gas%gacc(:, i) = take(nd)
    if (allocated(gas%metric)) then
      gas%metric(:, :, i) = reshape(take(nd*nd), [nd, nd])
      gas%gmap(:, :, i) = reshape(take(nd*nd), [nd, nd])
      gas%h_lo(i) = rec(p + 1)
      gas%h_hi(i) = rec(p + 2)
      p = p + 2
    end if
    if (allocated(gas%sigma)) gas%sigma(:, :, i) = reshape(take(nd*nd), [nd, nd])
    if (allocated(gas%visc_hold)) then
      gas%visc_hold(i) = nint(rec(p + 1))
      gas%approach(i) = rec(p + 2)
      p = p + 2
    end if
    if (allocated(gas%psi)) gas%psi(:, :, i) = reshape(take(nd*nd), [nd, nd])
    if (allocated(gas%tbin)) then
      gas%tbin(i) = nint(rec(p + 1))
      gas%ti_beg(i) = transfer(rec(p + 2), 1_i8)
      gas%ti_end(i) = transfer(rec(p + 3), 1_i8)
      p = p + 3
    end if
  contains
    function take(k) result(vals)
      integer, intent(in) :: k
      real(dp) :: vals(k)
      vals = rec(p + 1:p + k)
      p = p + k
    end function take
  end subroutine unpack_gas

  integer pure function dm_record_size(dm, nd) result(k)
    type(dm_t), intent(in) :: dm
    integer, intent(in) :: nd
    k = 3 + 3*nd
    if (allocated(dm%tbin)) k = k + 3
  end function dm_record_size

  subroutine pack_dm(dm, nd, i, rec)
    type(dm_t), intent(in) :: dm
    integer, intent(in) :: nd, i
    real(dp), intent(out) :: rec(:)
    rec(1) = transfer(dm%seq(i), 1.0_dp)
    rec(2) = transfer(dm%id(i), 1.0_dp)
    rec(3) = dm%m(i)
    rec(4:3 + nd) = dm%x(:, i)
    rec(4 + nd:3 + 2*nd) = dm%v(:, i)
    rec(4 + 2*nd:3 + 3*nd) = dm%acc(:, i)
    if (allocated(dm%tbin)) rec(4 + 3*nd:6 + 3*nd) = [real(dm%tbin(i), dp), transfer(dm%ti_beg(i), 1.0_dp), &
                                                      transfer(dm%ti_end(i), 1.0_dp)]
  end subroutine pack_dm

  subroutine unpack_dm(dm, nd, i, rec)
    type(dm_t), intent(inout) :: dm
    integer, intent(in) :: nd, i
    real(dp), intent(in) :: rec(:)
    dm%seq(i) = transfer(rec(1), 1_i8)
    dm%id(i) = transfer(rec(2), 1_i8)
    dm%m(i) = rec(3)
    dm%x(:, i) = rec(4:3 + nd)
    dm%v(:, i) = rec(4 + nd:3 + 2*nd)
    dm%acc(:, i) = rec(4 + 2*nd:3 + 3*nd)
    if (allocated(dm%tbin)) then
      dm%tbin(i) = nint(rec(4 + 3*nd))
      dm%ti_beg(i) = transfer(rec(5 + 3*nd), 1_i8)
      dm%ti_end(i) = transfer(rec(6 + 3*nd), 1_i8)
    end if
  end subroutine unpack_dm

  ! ------------------------------------------------------------------ migration

  !> Every rank keeps its own particles, each in cell order; the halo is dropped.  `nb`:
  !> cells per axis of the ordering (the PM mesh when there is one).  Collective.
  subroutine migrate_gas(dom, nd, box_size, nb, gas)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd, nb
    real(dp), intent(in) :: box_size(:)
    type(gas_t), intent(inout) :: gas
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    integer, allocatable :: dest(:), order(:)
    integer :: nrec, nrecv, i
    nrec = gas_record_size(gas, nd)
    allocate(dest(gas%n))
    do i = 1, gas%n
      dest(i) = owner_of(dom, gas%x(dom%axis, i))
    end do
    allocate(sbuf(nrec, gas%n))
    do i = 1, gas%n
      call pack_gas(gas, nd, i, sbuf(:, i))
    end do
    call route_records(dom, sbuf, dest, rbuf)
    nrecv = size(rbuf, 2)
    call cell_order(rbuf, 3, nd, box_size, nb, order)     ! x starts at word 3
    call resize_gas(gas, nrecv, 0)
    do i = 1, nrecv
      call unpack_gas(gas, nd, i, rbuf(:, order(i)))
    end do
  end subroutine migrate_gas

  subroutine migrate_dm(dom, nd, box_size, nb, dm)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd, nb
    real(dp), intent(in) :: box_size(:)
    type(dm_t), intent(inout) :: dm
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    integer, allocatable :: dest(:), order(:)
    integer :: nrec, nrecv, i
    nrec = dm_record_size(dm, nd)
    allocate(dest(dm%n), sbuf(nrec, dm%n))
    do i = 1, dm%n
      dest(i) = owner_of(dom, dm%x(dom%axis, i))
      call pack_dm(dm, nd, i, sbuf(:, i))
    end do
    call route_records(dom, sbuf, dest, rbuf)
    nrecv = size(rbuf, 2)
    call cell_order(rbuf, 4, nd, box_size, nb, order)     ! x starts at word 4
    call resize_dm(dm, nrecv)
    do i = 1, nrecv
      call unpack_dm(dm, nd, i, rbuf(:, order(i)))
    end do
  end subroutine migrate_dm

  !> Does any rank hold dark matter outside its slab?  Collective.
  logical function dm_outside_slab(dom, dm) result(any_out)
    type(domain_t), intent(in) :: dom
    type(dm_t), intent(in) :: dm
    integer :: i, e
    logical :: mine
    mine = .false.
    do i = 1, dm%n
      if (owner_of(dom, dm%x(dom%axis, i)) /= dom%rank) then
        mine = .true.
        exit
      end if
    end do
    any_out = mine
    if (dom%nranks > 1) call MPI_Allreduce(mine, any_out, 1, MPI_LOGICAL, MPI_LOR, dom%comm, e)
  end function dm_outside_slab

  !> Loaded on every rank alike: keep the particles of this rank's slab.  Local.
  subroutine keep_owned_gas(dom, nd, gas)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(gas_t), intent(inout) :: gas
    real(dp), allocatable :: rec(:, :)
    integer :: i, k, nrec
    if (dom%nranks == 1) return
    nrec = gas_record_size(gas, nd)
    allocate(rec(nrec, gas%n))
    k = 0
    do i = 1, gas%n
      if (owner_of(dom, gas%x(dom%axis, i)) /= dom%rank) cycle
      k = k + 1
      call pack_gas(gas, nd, i, rec(:, k))
    end do
    call resize_gas(gas, k, 0)
    do i = 1, k
      call unpack_gas(gas, nd, i, rec(:, i))
    end do
  end subroutine keep_owned_gas

  subroutine keep_owned_dm(dom, nd, dm)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(dm_t), intent(inout) :: dm
    real(dp), allocatable :: rec(:, :)
    integer :: i, k
    if (dom%nranks == 1) return
    allocate(rec(dm_record_size(dm, nd), dm%n))
    k = 0
    do i = 1, dm%n
      if (owner_of(dom, dm%x(dom%axis, i)) /= dom%rank) cycle
      k = k + 1
      call pack_dm(dm, nd, i, rec(:, k))
    end do
    call resize_dm(dm, k)
    do i = 1, k
      call unpack_dm(dm, nd, i, rec(:, i))
    end do
  end subroutine keep_owned_dm

  !> Send record sbuf(:, i) to rank dest(i); rbuf: what arrives, by source rank in order.
  subroutine route_records(dom, sbuf, dest, rbuf)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: sbuf(:, :)
    integer, intent(in) :: dest(:)
    real(dp), allocatable, intent(out) :: rbuf(:, :)
    real(dp), allocatable :: sorted(:, :)
    integer, allocatable :: scnt(:), sdsp(:), rcnt(:), rdsp(:), fill(:)
    integer :: nrec, n, i, q, e, k
    nrec = size(sbuf, 1)
    n = size(sbuf, 2)
    if (dom%nranks == 1) then
      rbuf = sbuf
      return
    end if
    allocate(scnt(0:dom%nranks - 1), sdsp(0:dom%nranks - 1), rcnt(0:dom%nranks - 1), &
             rdsp(0:dom%nranks - 1), fill(0:dom%nranks - 1))
    scnt = 0
    do i = 1, n
      scnt(dest(i)) = scnt(dest(i)) + 1
    end do
    call displacements(scnt, sdsp)
    allocate(sorted(nrec, n))
    fill = 0
    do i = 1, n                          ! grouped by destination, in their present order
      q = dest(i)
      k = sdsp(q) + fill(q) + 1
      sorted(:, k) = sbuf(:, i)
      fill(q) = fill(q) + 1
    end do
    call MPI_Alltoall(scnt, 1, MPI_INTEGER, rcnt, 1, MPI_INTEGER, dom%comm, e)
    call displacements(rcnt, rdsp)
    allocate(rbuf(nrec, sum(rcnt)))
    call MPI_Alltoallv(sorted, nrec*scnt, nrec*sdsp, MPI_DOUBLE_PRECISION, &
                       rbuf, nrec*rcnt, nrec*rdsp, MPI_DOUBLE_PRECISION, dom%comm, e)
  end subroutine route_records

  pure subroutine displacements(cnt, dsp)
    integer, intent(in) :: cnt(0:)
    integer, intent(out) :: dsp(0:)
    integer :: q
    dsp(0) = 0
    do q = 1, size(cnt) - 1
      dsp(q) = dsp(q - 1) + cnt(q - 1)
    end do
  end subroutine displacements

  !> The order of the records by their cell on an nb^nd grid (slab axis slowest, the first
  !> axis fastest, as a mesh is stored), ties by seq (word 1): a function of the set alone.
  !> `x0`: the word where the position starts.
  subroutine cell_order(rec, x0, nd, box_size, nb, order)
    real(dp), intent(in) :: rec(:, :), box_size(:)
    integer, intent(in) :: x0, nd, nb
    integer, allocatable, intent(out) :: order(:)
    integer(i8), allocatable :: key(:), seq(:)
    integer :: n, i, d, c
    n = size(rec, 2)
    allocate(key(n), seq(n), order(n))
    do i = 1, n
      key(i) = 0
      do d = nd, 1, -1              ! axis nd (the slab axis) slowest
        c = min(max(int(rec(x0 + d - 1, i)/box_size(d)*nb), 0), nb - 1)
        key(i) = key(i)*nb + c
      end do
      seq(i) = transfer(rec(1, i), 1_i8)
      order(i) = i
    end do
    call sort_by_keys(key, seq, order)
  end subroutine cell_order

  ! ------------------------------------------------------------------ halo

  !> After migrate_gas: send a copy of own particle p to rank q when p lies within
  !> max(r_p, R_q) of q's slab, r_p its search radius and R_q the largest search radius of
  !> q's own particles: then every pair (p, j) with j on q and |x_p - x_j| < max(r_p, r_j)
  !> has its copy of p on q.  Each particle goes at most once to each rank; distances
  !> through the periodic boundary count.  Collective.
  subroutine build_halo(dom, nd, radius, gas, halo)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    real(dp), intent(in) :: radius(:)      !< search radii of the own particles
    type(gas_t), intent(inout) :: gas
    type(halo_t), intent(inout) :: halo
    integer :: q, i, k, e
    integer, allocatable :: idx(:)
    real(dp), allocatable :: r_max(:)
    real(dp) :: mine
    if (allocated(halo%send_idx)) deallocate(halo%send_idx, halo%scnt, halo%sdsp, halo%rcnt, halo%rdsp)
    allocate(halo%scnt(0:dom%nranks - 1), halo%sdsp(0:dom%nranks - 1), halo%rcnt(0:dom%nranks - 1), &
             halo%rdsp(0:dom%nranks - 1), r_max(0:dom%nranks - 1))
    mine = 0.0_dp
    if (size(radius) > 0) mine = maxval(radius)
    r_max = mine
    if (dom%nranks > 1) call MPI_Allgather(mine, 1, MPI_DOUBLE_PRECISION, r_max, 1, MPI_DOUBLE_PRECISION, &
                                           dom%comm, e)
    halo%scnt = 0
    allocate(idx(max(1, gas%n*(dom%nranks - 1))))
    k = 0
    do q = 0, dom%nranks - 1
      if (q == dom%rank .or. .not. (dom%edges(q + 1) > dom%edges(q))) cycle   ! self, empty slabs
      do i = 1, gas%n
        if (slab_distance(dom, q, gas%x(dom%axis, i)) < max(radius(i), r_max(q))) then
          k = k + 1
          idx(k) = i
          halo%scnt(q) = halo%scnt(q) + 1
        end if
      end do
    end do
    halo%send_idx = idx(1:k)
    halo%nsend = k
    call displacements(halo%scnt, halo%sdsp)
    if (dom%nranks > 1) then
      call MPI_Alltoall(halo%scnt, 1, MPI_INTEGER, halo%rcnt, 1, MPI_INTEGER, dom%comm, e)
    else
      halo%rcnt = 0
    end if
    call displacements(halo%rcnt, halo%rdsp)
    halo%nrecv = sum(halo%rcnt)
    call resize_gas(gas, gas%n, halo%nrecv)
    call refresh_halo(dom, nd, gas, halo)
  end subroutine build_halo

  !> The halo copies take their owners' present values.  Collective.
  subroutine refresh_halo(dom, nd, gas, halo)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(gas_t), intent(inout) :: gas
    type(halo_t), intent(in) :: halo
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    integer :: nrec, k, e
    if (dom%nranks == 1 .or. .not. allocated(halo%scnt)) return
    nrec = gas_record_size(gas, nd)
    allocate(sbuf(nrec, halo%nsend), rbuf(nrec, halo%nrecv))
    do k = 1, halo%nsend
      call pack_gas(gas, nd, halo%send_idx(k), sbuf(:, k))
    end do
    call MPI_Alltoallv(sbuf, nrec*halo%scnt, nrec*halo%sdsp, MPI_DOUBLE_PRECISION, &
                       rbuf, nrec*halo%rcnt, nrec*halo%rdsp, MPI_DOUBLE_PRECISION, dom%comm, e)
    do k = 1, halo%nrecv
      call unpack_gas(gas, nd, gas%n + k, rbuf(:, k))
    end do
  end subroutine refresh_halo

  !> The halo copies' entries of a per-particle integer (1..n own, n+1.. halo) take their
  !> owners' values: a light refresh of one quantity (the time bins).  Collective.
  subroutine refresh_halo_ints(dom, n, halo, a)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: n
    type(halo_t), intent(in) :: halo
    integer, intent(inout) :: a(:)
    integer, allocatable :: sbuf(:), rbuf(:)
    integer :: e
    if (dom%nranks == 1 .or. .not. allocated(halo%scnt)) return
    allocate(rbuf(halo%nrecv))
    sbuf = a(halo%send_idx(1:halo%nsend))
    call MPI_Alltoallv(sbuf, halo%scnt, halo%sdsp, MPI_INTEGER, rbuf, halo%rcnt, halo%rdsp, MPI_INTEGER, &
                       dom%comm, e)
    a(n + 1:n + halo%nrecv) = rbuf
  end subroutine refresh_halo_ints

  ! ------------------------------------------------------------------ gathering

  !> Every rank's own gas, on every rank, in the loaded order (all%seq = 1..N).  Collective.
  subroutine gather_gas(dom, nd, gas, all)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(gas_t), intent(in) :: gas
    type(gas_t), intent(inout) :: all
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    integer :: nrec, i
    nrec = gas_record_size(gas, nd)
    allocate(sbuf(nrec, gas%n))
    do i = 1, gas%n
      call pack_gas(gas, nd, i, sbuf(:, i))
    end do
    call gather_records(dom, sbuf, rbuf)
    call allocate_gas_like(all, gas, nd, size(rbuf, 2))
    do i = 1, size(rbuf, 2)
      call unpack_gas(all, nd, int(transfer(rbuf(1, i), 1_i8)), rbuf(:, i))
    end do
  end subroutine gather_gas

  subroutine gather_dm(dom, nd, dm, all)
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: nd
    type(dm_t), intent(in) :: dm
    type(dm_t), intent(inout) :: all
    real(dp), allocatable :: sbuf(:, :), rbuf(:, :)
    integer :: i
    allocate(sbuf(dm_record_size(dm, nd), dm%n))
    do i = 1, dm%n
      call pack_dm(dm, nd, i, sbuf(:, i))
    end do
    call gather_records(dom, sbuf, rbuf)
    call allocate_dm(all, nd, size(rbuf, 2))
    if (allocated(dm%tbin)) call allocate_bins(size(rbuf, 2), all%tbin, all%ti_beg, all%ti_end)
    do i = 1, size(rbuf, 2)
      call unpack_dm(all, nd, int(transfer(rbuf(1, i), 1_i8)), rbuf(:, i))
    end do
  end subroutine gather_dm

  subroutine gather_records(dom, sbuf, rbuf)
    type(domain_t), intent(in) :: dom
    real(dp), intent(in) :: sbuf(:, :)
    real(dp), allocatable, intent(out) :: rbuf(:, :)
    integer, allocatable :: cnt(:), dsp(:)
    integer :: nrec, e
    nrec = size(sbuf, 1)
    if (dom%nranks == 1) then
      rbuf = sbuf
      return
    end if
    allocate(cnt(0:dom%nranks - 1), dsp(0:dom%nranks - 1))
    call MPI_Allgather(size(sbuf, 2), 1, MPI_INTEGER, cnt, 1, MPI_INTEGER, dom%comm, e)
    call displacements(cnt, dsp)
    allocate(rbuf(nrec, sum(cnt)))
    call MPI_Allgatherv(sbuf, nrec*size(sbuf, 2), MPI_DOUBLE_PRECISION, rbuf, nrec*cnt, nrec*dsp, &
                        MPI_DOUBLE_PRECISION, dom%comm, e)
  end subroutine gather_records
end module asph_exchange
