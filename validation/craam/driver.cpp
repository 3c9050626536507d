// Timing driver for CRAAM (marekpetrik/craam2 headers copied to /tmp/craam/src) on the
// bench_scale (a) instances exported by /tmp/craam/export.py.
//
// usage: driver <datadir> <repeats> [ops] [outdir]
//   ops: comma list of bellman,evaluate,solve_ppi,solve_mpi (default: all)
//   outdir: where the value vectors are written (cost convention), default /tmp/craam/out
//
// Conventions. rcmdp_lp minimises costs c against a maximising adversary. CRAAM maximises
// rewards against a minimising nature. The model given to CRAAM has reward -c(s,a) on every
// transition of (s,a); the Bellman row is evaluated at -v. Every value CRAAM returns is
// negated before it is printed / written, so the output is in rcmdp_lp's cost convention.
//
// What is called (the same calls as solvers.hpp @ 36dae95 (rcraam/inst/include) makes):
//   bellman   : algorithms::mpi_jac(SARobustBellman(mdp, robust_l1), gamma, -v,
//               iterations_pi=1, maxresidual_pi=0, iterations_vi=0)
//               = rsolve_mpi(mdp, gamma, robust_l1, -v, {}, 1, 0, 0): exactly one Jacobi
//               application of (T w)(s) = max_a [r(s,a) + gamma min_{p in P_sa} p.w] for all s.
//   evaluate  : algorithms::rppi(SRobustBellman(mdp, SA-L1-as-SNature, pi), gamma, {}, MAXITER,
//               tol, 1.0, gamma^2, MDPSolver::pi) = the body of rsolve_s_ppi_r (robust PPI for a
//               fixed randomised policy; nature's MDP solved by policy iteration with a dense LU).
//               The nature passed is the (s,a)-rectangular L1 nature written as an SNature
//               (sa_l1_as_snature below): for the fixed pi it returns
//               sum_a pi(a|s) worstcase_l1(z_a, pbar_sa, psi_sa), i.e. nature picks each
//               (s,a) row independently, which is the s,a-rectangular problem of rcmdp_lp.
//   solve_ppi : algorithms::rppi(SARobustBellman(mdp, robust_l1), gamma, {}, MAXITER, tol, 1.0,
//               gamma^2, MDPSolver::pi) = the body of rsolve_ppi.
//   solve_mpi : algorithms::mpi_jac(SARobustBellman(mdp, robust_l1), gamma, {}, MAXITER, tol,
//               MAXITER, 0.9) = the body of rsolve_mpi (defaults except the tolerance).
// check_model (solvers.hpp's input check) is not called: it validates the model only.

#include "craam/MDP.hpp"
#include "craam/Solution.hpp"
#include "craam/algorithms/bellman_mdp.hpp"
#include "craam/algorithms/iteration_methods.hpp"
#include "craam/algorithms/nature_declarations.hpp"
#include "craam/algorithms/nature_response.hpp"

#include <chrono>
#include <cstdio>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>
#ifdef _OPENMP
#include <omp.h>
#endif

using namespace craam;
using namespace craam::algorithms;
using std::string;
using std::vector;

template <class T> static vector<T> read_bin(const string& path) {
    std::ifstream f(path, std::ios::binary | std::ios::ate);
    if (!f) throw std::runtime_error("cannot open " + path);
    auto sz = f.tellg();
    f.seekg(0);
    vector<T> out(size_t(sz) / sizeof(T));
    f.read(reinterpret_cast<char*>(out.data()), sz);
    return out;
}

static void write_bin(const string& path, const numvec& x) {
    std::ofstream f(path, std::ios::binary);
    f.write(reinterpret_cast<const char*>(x.data()), x.size() * sizeof(double));
}

/// Driver code (not CRAAM): the s,a-rectangular L1 nature in CRAAM's SNature interface.
/// With the decision maker's policy given, each action's row is chosen independently by
/// CRAAM's worstcase_l1 and the state's value is the pi-weighted sum. Without a policy
/// (not used here) it returns the best deterministic action (optimal for s,a-rect sets).
struct sa_l1_as_snature {
    numvecvec budgets;
    std::tuple<numvec, vector<numvec>, prec_t>
    operator()(long stateid, const numvec& policy, const vector<numvec>& nominalprobs,
               const vector<numvec>& zvalues) const {
        const size_t na = nominalprobs.size();
        vector<numvec> probs(na);
        numvec vals(na);
        for (size_t a = 0; a < na; ++a) {
            auto res = worstcase_l1(zvalues[a], nominalprobs[a], budgets[stateid][a]);
            probs[a] = std::move(res.first);
            vals[a] = res.second;
        }
        if (!policy.empty()) {
            prec_t value = 0;
            for (size_t a = 0; a < na; ++a) value += policy[a] * vals[a];
            return {policy, std::move(probs), value};
        }
        size_t best = size_t(std::max_element(vals.begin(), vals.end()) - vals.begin());
        numvec dist(na, 0.0);
        dist[best] = 1.0;
        return {dist, std::move(probs), vals[best]};
    }
};

struct Instance {
    long S, A, k;
    double gamma, psi;
    long nnz;
    MDP mdp;
    numvecvec budgets;
    numvecvec policy;
    numvec v;
};

static Instance load(const string& dir) {
    Instance I;
    {
        std::ifstream m(dir + "/meta.txt");
        m >> I.S >> I.A >> I.k >> I.gamma >> I.nnz >> I.psi;
    }
    auto ts = read_bin<int32_t>(dir + "/trip_s.i32");
    auto ta = read_bin<int32_t>(dir + "/trip_a.i32");
    auto tt = read_bin<int32_t>(dir + "/trip_t.i32");
    auto tp = read_bin<double>(dir + "/trip_p.f64");
    auto costs = read_bin<double>(dir + "/costs.f64");
    auto radius = read_bin<double>(dir + "/radius.f64");
    auto pol = read_bin<double>(dir + "/policy.f64");
    I.v = read_bin<double>(dir + "/v.f64");
    I.mdp = MDP(I.S);
    for (size_t i = 0; i < tp.size(); ++i)
        add_transition(I.mdp, ts[i], ta[i], tt[i], tp[i], -costs[size_t(ts[i]) * I.A + ta[i]]);
    I.budgets.assign(I.S, numvec(I.A));
    I.policy.assign(I.S, numvec(I.A));
    for (long s = 0; s < I.S; ++s)
        for (long a = 0; a < I.A; ++a) {
            I.budgets[s][a] = radius[s * I.A + a];
            I.policy[s][a] = pol[s * I.A + a];
        }
    return I;
}

template <class F> static std::pair<double, typename std::invoke_result<F>::type>
best_of(int reps, F&& f) {
    double best = 1e300;
    typename std::invoke_result<F>::type out;
    for (int r = 0; r < reps; ++r) {
        auto t0 = std::chrono::steady_clock::now();
        out = f();
        auto t1 = std::chrono::steady_clock::now();
        best = std::min(best, std::chrono::duration<double>(t1 - t0).count());
    }
    return {best, std::move(out)};
}

static void report(const string& inst, const string& op, int threads, double t,
                   const numvec& craam_values, long iters, double residual,
                   const string& outdir, const string& note) {
    numvec vals(craam_values.size());
    for (size_t i = 0; i < vals.size(); ++i) vals[i] = -craam_values[i]; // cost convention
    double sum = 0;
    for (double x : vals) sum += x;
    std::ostringstream os;
    os << std::setprecision(17) << "RESULT inst=" << inst << " op=" << op
       << " threads=" << threads << " best_s=" << t << " v0=" << vals[0] << " v1=" << vals[1]
       << " v2=" << vals[2] << " checksum=" << sum << " iterations=" << iters
       << " residual=" << residual << " note=" << note;
    std::cout << os.str() << std::endl;
    write_bin(outdir + "/craam_" + inst + "_" + op + "_t" + std::to_string(threads) + ".f64",
              vals);
}

int main(int argc, char** argv) {
    if (argc < 3) {
        std::cerr << "usage: driver <datadir> <repeats> [ops] [outdir]\n";
        return 2;
    }
    string dir = argv[1];
    int reps = std::stoi(argv[2]);
    string ops = argc > 3 ? argv[3] : "bellman,evaluate,solve_ppi,solve_mpi";
    string outdir = argc > 4 ? argv[4] : "/tmp/craam/out";
    string inst = dir.substr(dir.find_last_of('/') + 1);
    int threads = 1;
#ifdef _OPENMP
    threads = omp_get_max_threads();
#endif
    auto has = [&](const string& op) { return ("," + ops + ",").find("," + op + ",") != string::npos; };

    auto tl0 = std::chrono::steady_clock::now();
    Instance I = load(dir);
    double tload = std::chrono::duration<double>(std::chrono::steady_clock::now() - tl0).count();
    std::cout << "LOAD inst=" << inst << " S=" << I.S << " A=" << I.A << " nnz=" << I.nnz
              << " psi=" << I.psi << " gamma=" << I.gamma << " threads=" << threads
              << " load_s=" << tload << std::endl;

    const double gamma = I.gamma;
    // tolerance on the Bellman residual: ||v - v*|| <= residual / (1 - gamma) = 1e-10
    const double tol = 1e-10 * (1.0 - gamma);
    const SANature nature = nats::robust_l1(I.budgets);

    if (has("bellman")) {
        numvec w(I.v.size());
        for (size_t i = 0; i < w.size(); ++i) w[i] = -I.v[i];
        auto [t, sol] = best_of(reps, [&]() {
            return mpi_jac(SARobustBellman(I.mdp, nature), gamma, w, 1ul, 0.0, 0ul, 0.9);
        });
        report(inst, "bellman", threads, t, sol.valuefunction, sol.iterations, sol.residual,
               outdir, "mpi_jac(1 sweep, no inner VI)");
    }
    if (has("evaluate")) {
        const SNature snat = sa_l1_as_snature{I.budgets};
        auto [t, sol] = best_of(reps, [&]() {
            return rppi(SRobustBellman(I.mdp, snat, I.policy), gamma, numvec(0), MAXITER, tol,
                        1.0, gamma * gamma, MDPSolver::pi);
        });
        report(inst, "evaluate", threads, t, sol.valuefunction, sol.iterations, sol.residual,
               outdir, "rppi(SRobustBellman(fixed pi), MDPSolver::pi)=rsolve_s_ppi_r body");
    }
    if (has("solve_ppi")) {
        auto [t, sol] = best_of(reps, [&]() {
            return rppi(SARobustBellman(I.mdp, nature, indvec(0)), gamma, numvec(0), MAXITER,
                        tol, 1.0, gamma * gamma, MDPSolver::pi);
        });
        report(inst, "solve_ppi", threads, t, sol.valuefunction, sol.iterations, sol.residual,
               outdir, "rppi(SARobustBellman, MDPSolver::pi)=rsolve_ppi body");
    }
    if (has("solve_mpi")) {
        auto [t, sol] = best_of(reps, [&]() {
            return mpi_jac(SARobustBellman(I.mdp, nature, indvec(0)), gamma, numvec(0),
                           MAXITER, tol, MAXITER, 0.9);
        });
        report(inst, "solve_mpi", threads, t, sol.valuefunction, sol.iterations, sol.residual,
               outdir, "mpi_jac(SARobustBellman, vi_rel=0.9)=rsolve_mpi body");
    }
    return 0;
}
