//! GP regression with an ARD squared-exponential kernel, ML-II hyper-parameters, incremental Cholesky; contextual GP-UCB
