!> Small dense matrices (D x D, D <= 3) for the smoothing tensors: symmetric eigen-
!> decomposition, functions of symmetric matrices, the matrix exponential, inverse.
module asph_matrix
  use asph_kinds, only: dp
  implicit none
  private
  public :: sym_eigen, sym_function, expm, inverse, determinant, sym_quadratic

contains

  !> Eigenvalues lam (ascending) and orthonormal eigenvectors (columns of vec) of a
  !> symmetric matrix a (cyclic Jacobi; exact in 1D, a few sweeps in 2D and 3D).
  pure subroutine sym_eigen(n, a, lam, vec)
    integer, intent(in) :: n
    real(dp), intent(in) :: a(n, n)
    real(dp), intent(out) :: lam(n), vec(n, n)
    real(dp) :: b(n, n), theta, t, c, s, tau, off, app, aqq, apq, tmp, half_diff, rad
    integer :: p, q, k, sweep
    select case (n)           ! closed forms in 1D and 2D (the hot paths of ASPH)
    case (1)
      lam(1) = a(1, 1)
      vec(1, 1) = 1.0_dp
      return
    case (2)
      half_diff = 0.5_dp*(a(1, 1) - a(2, 2))
      rad = sqrt(half_diff*half_diff + a(1, 2)*a(1, 2))
      lam(1) = 0.5_dp*(a(1, 1) + a(2, 2)) - rad
      lam(2) = 0.5_dp*(a(1, 1) + a(2, 2)) + rad
      if (rad == 0.0_dp) then
        vec = reshape([1.0_dp, 0.0_dp, 0.0_dp, 1.0_dp], [2, 2])
      else
        theta = 0.5_dp*atan2(a(1, 2), half_diff)   ! angle of the larger eigenvalue's vector
        c = cos(theta)
        s = sin(theta)
        vec(:, 2) = [c, s]
        vec(:, 1) = [-s, c]
      end if
      return
    end select
    b = a
    vec = 0.0_dp
    do k = 1, n
      vec(k, k) = 1.0_dp
    end do
    do sweep = 1, 30
      off = 0.0_dp
      do p = 1, n - 1
        do q = p + 1, n
          off = off + b(p, q)**2
        end do
      end do
      if (off <= 1e-30_dp*max(1e-300_dp, sum([(b(k, k)**2, k = 1, n)]))) exit
      do p = 1, n - 1
        do q = p + 1, n
          apq = b(p, q)
          if (apq == 0.0_dp) cycle
          app = b(p, p)
          aqq = b(q, q)
          theta = (aqq - app)/(2.0_dp*apq)
          t = sign(1.0_dp, theta)/(abs(theta) + sqrt(theta*theta + 1.0_dp))
          c = 1.0_dp/sqrt(t*t + 1.0_dp)
          s = t*c
          tau = s/(1.0_dp + c)
          b(p, p) = app - t*apq
          b(q, q) = aqq + t*apq
          b(p, q) = 0.0_dp
          b(q, p) = 0.0_dp
          do k = 1, n
            if (k /= p .and. k /= q) then
              tmp = b(k, p)
              b(k, p) = tmp - s*(b(k, q) + tau*tmp)
              b(k, q) = b(k, q) + s*(tmp - tau*b(k, q))
              b(p, k) = b(k, p)
              b(q, k) = b(k, q)
            end if
            tmp = vec(k, p)
            vec(k, p) = tmp - s*(vec(k, q) + tau*tmp)
            vec(k, q) = vec(k, q) + s*(tmp - tau*vec(k, q))
          end do
        end do
      end do
    end do
    do k = 1, n
      lam(k) = b(k, k)
    end do
    call sort_pairs(n, lam, vec)
  end subroutine sym_eigen

  pure subroutine sort_pairs(n, lam, vec)
    integer, intent(in) :: n
    real(dp), intent(inout) :: lam(n), vec(n, n)
    integer :: i, j
    real(dp) :: t, col(n)
    do i = 2, n
      do j = i, 2, -1
        if (lam(j - 1) <= lam(j)) exit
        t = lam(j)
        lam(j) = lam(j - 1)
        lam(j - 1) = t
        col = vec(:, j)
        vec(:, j) = vec(:, j - 1)
        vec(:, j - 1) = col
      end do
    end do
  end subroutine sort_pairs

  !> V diag(f) V^T: rebuild a symmetric matrix from eigenvectors and new eigenvalues.
  pure function sym_function(n, vec, f) result(a)
    integer, intent(in) :: n
    real(dp), intent(in) :: vec(n, n), f(n)
    real(dp) :: a(n, n)
    integer :: i, j, k
    do j = 1, n
      do i = 1, n
        a(i, j) = 0.0_dp
        do k = 1, n
          a(i, j) = a(i, j) + f(k)*vec(i, k)*vec(j, k)
        end do
      end do
    end do
  end function sym_function

  !> exp(a) for a general small matrix: scaling and squaring with a degree-12 Taylor
  !> polynomial (error far below round-off once |a|/2^s <= 0.5).
  pure function expm(n, a) result(e)
    integer, intent(in) :: n
    real(dp), intent(in) :: a(n, n)
    real(dp) :: e(n, n), b(n, n), term(n, n)
    real(dp) :: norm
    integer :: s, k
    if (n == 1) then
      e(1, 1) = exp(a(1, 1))
      return
    end if
    if (n == 2) then       ! the same series on fixed-size arrays: no temporaries (the ASPH tensor, per particle and step)
      e = expm_2(a)
      return
    end if
    norm = maxval(sum(abs(a), dim=1))
    s = 0
    if (norm > 0.5_dp) s = ceiling(log(norm/0.5_dp)/log(2.0_dp))
    b = a/2.0_dp**s
    e = 0.0_dp
    term = 0.0_dp
    do k = 1, n
      e(k, k) = 1.0_dp
      term(k, k) = 1.0_dp
    end do
    do k = 1, 12
      term = matmul(term, b)/k
      e = e + term
    end do
    do k = 1, s
      e = matmul(e, e)
    end do
  end function expm

  !> expm for n = 2: the same scaling, Taylor terms and squarings as expm.
  pure function expm_2(a) result(e)
    real(dp), intent(in) :: a(2, 2)
    real(dp) :: e(2, 2), b(2, 2), term(2, 2)
    real(dp) :: norm
    integer :: s, k
    norm = maxval(sum(abs(a), dim=1))
    s = 0
    if (norm > 0.5_dp) s = ceiling(log(norm/0.5_dp)/log(2.0_dp))
    b = a/2.0_dp**s
    e = reshape([1.0_dp, 0.0_dp, 0.0_dp, 1.0_dp], [2, 2])
    term = e
    do k = 1, 12
      term = matmul(term, b)/k
      e = e + term
    end do
    do k = 1, s
      e = matmul(e, e)
    end do
  end function expm_2

  pure real(dp) function determinant(n, a)
    integer, intent(in) :: n
    real(dp), intent(in) :: a(n, n)
    select case (n)
    case (1)
      determinant = a(1, 1)
    case (2)
      determinant = a(1, 1)*a(2, 2) - a(1, 2)*a(2, 1)
    case default
      determinant = a(1, 1)*(a(2, 2)*a(3, 3) - a(2, 3)*a(3, 2)) - a(1, 2)*(a(2, 1)*a(3, 3) - a(2, 3)*a(3, 1)) &
                    + a(1, 3)*(a(2, 1)*a(3, 2) - a(2, 2)*a(3, 1))
    end select
  end function determinant

  !> Inverse by the adjugate; ok = .false. when |det| is below tol times the scale^n.
  pure subroutine inverse(n, a, ainv, ok, tol)
    integer, intent(in) :: n
    real(dp), intent(in) :: a(n, n), tol
    real(dp), intent(out) :: ainv(n, n)
    logical, intent(out) :: ok
    real(dp) :: det, scale
    det = determinant(n, a)
    scale = maxval(abs(a))
    ok = abs(det) > tol*scale**n .and. scale > 0.0_dp
    ainv = 0.0_dp
    if (.not. ok) return
    select case (n)
    case (1)
      ainv(1, 1) = 1.0_dp/a(1, 1)
    case (2)
      ainv(1, 1) = a(2, 2)
      ainv(2, 2) = a(1, 1)
      ainv(1, 2) = -a(1, 2)
      ainv(2, 1) = -a(2, 1)
      ainv = ainv/det
    case default
      ainv(1, 1) = a(2, 2)*a(3, 3) - a(2, 3)*a(3, 2)
      ainv(1, 2) = a(1, 3)*a(3, 2) - a(1, 2)*a(3, 3)
      ainv(1, 3) = a(1, 2)*a(2, 3) - a(1, 3)*a(2, 2)
      ainv(2, 1) = a(2, 3)*a(3, 1) - a(2, 1)*a(3, 3)
      ainv(2, 2) = a(1, 1)*a(3, 3) - a(1, 3)*a(3, 1)
      ainv(2, 3) = a(1, 3)*a(2, 1) - a(1, 1)*a(2, 3)
      ainv(3, 1) = a(2, 1)*a(3, 2) - a(2, 2)*a(3, 1)
      ainv(3, 2) = a(1, 2)*a(3, 1) - a(1, 1)*a(3, 2)
      ainv(3, 3) = a(1, 1)*a(2, 2) - a(1, 2)*a(2, 1)
      ainv = ainv/det
    end select
  end subroutine inverse
  !> x^T M x for a symmetric M, written out (the inner loop of the ASPH kernel and of
  !> its neighbour search); x has at least ndim entries.
  pure real(dp) function sym_quadratic(ndim, m, x) result(q)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: m(ndim, ndim), x(*)
    select case (ndim)
    case (1)
      q = m(1, 1)*x(1)*x(1)
    case (2)
      q = m(1, 1)*x(1)*x(1) + 2.0_dp*m(1, 2)*x(1)*x(2) + m(2, 2)*x(2)*x(2)
    case default
      q = m(1, 1)*x(1)*x(1) + m(2, 2)*x(2)*x(2) + m(3, 3)*x(3)*x(3) + &
          2.0_dp*(m(1, 2)*x(1)*x(2) + m(1, 3)*x(1)*x(3) + m(2, 3)*x(2)*x(3))
    end select
  end function sym_quadratic
end module asph_matrix
